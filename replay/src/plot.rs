//! PNG plots of signals that differ: recorded vs replayed over the whole
//! replay (top) and around the signal's first divergence (bottom).
//!
//! Text uses the font `evsil run`'s plots register (see
//! `evsil_report::plot::text_available`: `$EVSIL_FONT`, else the embedded
//! DejaVu Sans).

use super::compare::Series;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

const FONT: &str = "sans-serif";
const RECORDED: RGBColor = RGBColor(31, 119, 180);
const REPLAYED: RGBColor = RGBColor(214, 39, 40);
const MARK: RGBColor = RGBColor(120, 120, 120);

fn err<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

fn span(points: &[(f64, f64, f64)]) -> ((f64, f64), (f64, f64)) {
    let mut x = (f64::INFINITY, f64::NEG_INFINITY);
    let mut y = (f64::INFINITY, f64::NEG_INFINITY);
    for &(t, a, b) in points {
        x = (x.0.min(t), x.1.max(t));
        y = (y.0.min(a.min(b)), y.1.max(a.max(b)));
    }
    let pad = |(lo, hi): (f64, f64), p: f64| {
        if !(lo.is_finite() && hi.is_finite()) {
            (0.0, 1.0)
        } else if hi - lo < 1e-9 {
            (lo - 1.0, hi + 1.0)
        } else {
            let d = (hi - lo) * p;
            (lo - d, hi + d)
        }
    };
    (pad(x, 0.0), pad(y, 0.08))
}

/// CAN values hold until the next frame: draw them as steps. Repeated and
/// collinear points are dropped, so every join is a right angle (plotters
/// mitres the joins of thick lines; a degenerate join grows a spike).
fn steps(points: &[(f64, f64, f64)], pick: fn(&(f64, f64, f64)) -> f64) -> Vec<(f64, f64)> {
    let mut out: Vec<(f64, f64)> = Vec::with_capacity(points.len() * 2);
    let mut push = |p: (f64, f64)| {
        let n = out.len();
        match (n.checked_sub(2).and_then(|i| out.get(i)).copied(), out.last().copied()) {
            (_, Some(last)) if last == p => {}
            // Three in a row on one horizontal or vertical line: move the middle one.
            (Some(a), Some(b)) if (a.1 == b.1 && b.1 == p.1) || (a.0 == b.0 && b.0 == p.0) => {
                if let Some(l) = out.last_mut() {
                    *l = p;
                }
            }
            _ => out.push(p),
        }
    };
    for w in points.windows(2) {
        if let [a, b] = w {
            push((a.0, pick(a)));
            push((b.0, pick(a)));
        }
    }
    if let Some(last) = points.last() {
        push((last.0, pick(last)));
    }
    out
}

fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    caption: &str,
    y_desc: &str,
    points: &[(f64, f64, f64)],
    mark_s: Option<f64>,
    text: bool,
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let (xr, yr) = span(points);
    let mut b = ChartBuilder::on(area);
    b.margin(12);
    if text {
        b.caption(caption, (FONT, 20)).x_label_area_size(40).y_label_area_size(70);
    } else {
        b.x_label_area_size(4).y_label_area_size(4);
    }
    let mut chart = b.build_cartesian_2d(xr.0..xr.1, yr.0..yr.1).map_err(err)?;
    let mut mesh = chart.configure_mesh();
    if text {
        mesh.x_desc("scenario time [s]").y_desc(y_desc).label_style((FONT, 14)).axis_desc_style((FONT, 15));
    } else {
        mesh.x_labels(0).y_labels(0);
    }
    mesh.light_line_style(RGBColor(235, 235, 235)).draw().map_err(err)?;
    if let Some(t) = mark_s {
        chart
            .draw_series(DashedLineSeries::new(vec![(t, yr.0), (t, yr.1)], 6, 6, MARK.stroke_width(1)))
            .map_err(err)?;
    }
    let rec =
        chart.draw_series(LineSeries::new(steps(points, |p| p.1), RECORDED.stroke_width(3))).map_err(err)?;
    if text {
        rec.label("recorded (log)")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RECORDED.stroke_width(3)));
    }
    let rep = chart
        .draw_series(DashedLineSeries::new(steps(points, |p| p.2), 7, 4, REPLAYED.stroke_width(2)))
        .map_err(err)?;
    if text {
        rep.label("replayed")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], REPLAYED.stroke_width(2)));
        chart
            .configure_series_labels()
            .label_font((FONT, 14))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(err)?;
    }
    Ok(())
}

/// Draws one signal: `name` (Message.Signal), its unit, the series and the
/// time of its first divergence.
pub fn signal_png(
    path: &Path,
    name: &str,
    unit: &str,
    series: &Series,
    first_s: Option<f64>,
    text: bool,
) -> Result<(), String> {
    let root = BitMapBackend::new(path, (1280, 900)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let y_desc = if unit.is_empty() { name.to_string() } else { format!("{name} [{unit}]") };
    let panes = root.split_evenly((2, 1));
    let (Some(top), Some(bottom)) = (panes.first(), panes.get(1)) else { return Err("layout".into()) };
    panel(top, &format!("{name}: whole replay"), &y_desc, &series.full, first_s, text)?;
    let zoom = if series.zoom.is_empty() { &series.full } else { &series.zoom };
    panel(bottom, &format!("{name}: around the first divergence"), &y_desc, zoom, first_s, text)?;
    root.present().map_err(err)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steps_have_only_right_angle_joins() {
        let pts = [(0.0, 1.0, 0.0), (1.0, 1.0, 0.0), (2.0, 3.0, 0.0), (3.0, 3.0, 0.0), (4.0, 1.0, 0.0)];
        let s = steps(&pts, |p| p.1);
        assert_eq!(s, vec![(0.0, 1.0), (2.0, 1.0), (2.0, 3.0), (4.0, 3.0), (4.0, 1.0)]);
        assert!(s.windows(2).all(|w| w[0] != w[1]));
        assert_eq!(steps(&[(1.0, 2.0, 0.0)], |p| p.1), vec![(1.0, 2.0)]);
        assert!(steps(&[], |p| p.1).is_empty());
    }

    #[test]
    fn draws_a_png_with_and_without_text() -> Result<(), String> {
        let mut s = Series::default();
        s.full = (0..500)
            .map(|k| {
                (f64::from(k) * 0.01, f64::from(k % 50), f64::from(k % 50) + f64::from(u8::from(k > 300)))
            })
            .collect();
        s.zoom = s.full.iter().skip(290).take(20).copied().collect();
        let dir = std::env::temp_dir().join(format!("evsil-replay-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).map_err(err)?;
        for text in [false, evsil_report::plot::text_available()] {
            let p = dir.join(format!("x-{text}.png"));
            signal_png(&p, "VCU_MotorCmd.MotorTorqueReq", "Nm", &s, Some(3.01), text)?;
            let bytes = std::fs::read(&p).map_err(err)?;
            assert!(bytes.starts_with(b"\x89PNG"), "not a PNG");
        }
        // Degenerate input: one point, no zoom.
        let mut one = Series::default();
        one.full = vec![(1.0, 2.0, 2.0)];
        signal_png(&dir.join("one.png"), "A.B", "", &one, None, false)?;
        std::fs::remove_dir_all(&dir).map_err(err)
    }
}
