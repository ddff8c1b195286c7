//! PNG plots of a trace (plotters, bitmap backend).
//!
//! Text needs a TrueType font registered with plotters at run time (the
//! `ab_glyph` font backend has no system font lookup): `$EVSIL_FONT` when set,
//! else DejaVu Sans, compiled into the binary (the `dejavu` crate; the font's
//! licence is in `report/FONT-LICENSE`), so no font package is needed. Long traces are reduced to at most [`MAX_POINTS`] points per line by
//! keeping each bucket's minimum and maximum, so peaks survive and plotting a
//! 10^6-row trace takes well under a second.

use super::criteria::MetricValue;
use super::summary::Summary;
use super::trace::TraceRow;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// Points per line at most (pairs of bucket minimum and maximum).
pub const MAX_POINTS: usize = 4000;

const FONT: &str = "sans-serif";

/// The font the plots use when `$EVSIL_FONT` is not set: DejaVu Sans 2.37,
/// compiled in (licence: `report/FONT-LICENSE`).
pub fn embedded_font() -> &'static [u8] {
    dejavu::sans::regular()
}

/// Where the plots' font came from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FontSource {
    /// The file `$EVSIL_FONT` names.
    File(PathBuf),
    /// DejaVu Sans, compiled in.
    Embedded,
    /// None could be registered: plots without text.
    None,
}

/// Registers the plots' font with plotters: the file `font_file` names (a
/// `.ttf`; `$EVSIL_FONT` in [`text_available`]) if it loads, else the
/// embedded DejaVu Sans. A file that does not load is warned about, naming it
/// and why.
pub fn register_font(font_file: Option<&Path>) -> FontSource {
    if let Some(path) = font_file {
        match std::fs::read(path) {
            Ok(bytes) => {
                // plotters keeps fonts for the process's lifetime: leak the one buffer.
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font(FONT, FontStyle::Normal, bytes).is_ok() {
                    tracing::debug!(font = %path.display(), "plot font registered");
                    return FontSource::File(path.to_path_buf());
                }
                tracing::warn!(font = %path.display(), "EVSIL_FONT is not a TrueType font; using the embedded DejaVu Sans");
            }
            Err(e) => {
                tracing::warn!(font = %path.display(), error = %e, "cannot read EVSIL_FONT; using the embedded DejaVu Sans");
            }
        }
    }
    if plotters::style::register_font(FONT, FontStyle::Normal, embedded_font()).is_ok() {
        return FontSource::Embedded;
    }
    tracing::warn!("the embedded DejaVu Sans did not load; plots are drawn without text");
    FontSource::None
}

/// Registers the plots' font once per process (`$EVSIL_FONT`, else the
/// embedded DejaVu Sans). Returns whether plots can have text.
pub fn text_available() -> bool {
    static REGISTERED: OnceLock<FontSource> = OnceLock::new();
    let source = REGISTERED.get_or_init(|| {
        let env = std::env::var_os("EVSIL_FONT").filter(|v| !v.is_empty()).map(PathBuf::from);
        register_font(env.as_deref())
    });
    *source != FontSource::None
}

/// A line to draw.
struct Line {
    label: String,
    color: RGBColor,
    points: Vec<(f64, f64)>,
    dashed: bool,
}

const BLUE_: RGBColor = RGBColor(31, 119, 180);
const ORANGE: RGBColor = RGBColor(255, 127, 14);
const GREEN_: RGBColor = RGBColor(44, 160, 44);
const RED_: RGBColor = RGBColor(214, 39, 40);
const PURPLE: RGBColor = RGBColor(148, 103, 189);
const GREY: RGBColor = RGBColor(100, 100, 100);

/// One signal over time, reduced to at most [`MAX_POINTS`] points (bucket
/// minimum and maximum, in time order); rows without the value are skipped.
fn series(rows: &[TraceRow], get: fn(&TraceRow) -> Option<f64>) -> Vec<(f64, f64)> {
    let per_bucket = rows.len().div_ceil(MAX_POINTS / 2).max(1);
    let mut out = Vec::with_capacity(rows.len().min(MAX_POINTS));
    for bucket in rows.chunks(per_bucket) {
        let mut lo: Option<(usize, f64)> = None;
        let mut hi: Option<(usize, f64)> = None;
        for (i, v) in bucket.iter().enumerate().filter_map(|(i, r)| get(r).map(|v| (i, v))) {
            if lo.is_none_or(|(_, m)| v < m) {
                lo = Some((i, v));
            }
            if hi.is_none_or(|(_, m)| v > m) {
                hi = Some((i, v));
            }
        }
        let (Some(lo), Some(hi)) = (lo, hi) else { continue };
        let time = |i: usize| bucket.get(i).map_or(0.0, TraceRow::time_s);
        let (a, b) = if lo.0 <= hi.0 { (lo, hi) } else { (hi, lo) };
        out.push((time(a.0), a.1));
        if b.0 != a.0 {
            out.push((time(b.0), b.1));
        }
    }
    out
}

fn line(label: &str, color: RGBColor, points: Vec<(f64, f64)>) -> Line {
    Line { label: label.to_string(), color, points, dashed: false }
}

fn span(lo: f64, hi: f64, pad: f64) -> (f64, f64) {
    if !(lo.is_finite() && hi.is_finite()) {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-9 {
        return (lo - 1.0, hi + 1.0);
    }
    let p = (hi - lo) * pad;
    (lo - p, hi + p)
}

fn y_span(lines: &[Line]) -> (f64, f64) {
    let (lo, hi) = lines
        .iter()
        .flat_map(|l| l.points.iter())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &(_, y)| (lo.min(y), hi.max(y)));
    span(lo, hi, 0.05)
}

type DrawResult = Result<(), String>;

fn err<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

/// One chart: lines over time in `area`, with optional caption and fixed y range.
fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    caption: Option<&str>,
    y_desc: &str,
    x_range: (f64, f64),
    y_range: Option<(f64, f64)>,
    lines: &[Line],
    text: bool,
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let (y0, y1) = y_range.unwrap_or_else(|| y_span(lines));
    let mut builder = ChartBuilder::on(area);
    builder.margin(12);
    if text {
        if let Some(c) = caption {
            builder.caption(c, (FONT, 22));
        }
        builder.x_label_area_size(40).y_label_area_size(70);
    } else {
        builder.x_label_area_size(4).y_label_area_size(4);
    }
    let mut chart = builder.build_cartesian_2d(x_range.0..x_range.1, y0..y1).map_err(err)?;
    let mut mesh = chart.configure_mesh();
    if text {
        mesh.x_desc("time [s]").y_desc(y_desc).label_style((FONT, 14)).axis_desc_style((FONT, 15));
    } else {
        mesh.x_labels(0).y_labels(0);
    }
    mesh.light_line_style(RGBColor(235, 235, 235)).draw().map_err(err)?;
    for l in lines {
        // Data lines are 1 px: plotters draws thick polylines with mitred joins,
        // and the sharp zigzags of min/max-reduced series then grow spikes far
        // outside the chart.
        let style = l.color.stroke_width(if l.dashed { 2 } else { 1 });
        let anno = if l.dashed {
            chart.draw_series(DashedLineSeries::new(l.points.iter().copied(), 8, 6, style)).map_err(err)?
        } else {
            chart.draw_series(LineSeries::new(l.points.iter().copied(), style)).map_err(err)?
        };
        if text && !l.label.is_empty() {
            let c = l.color;
            anno.label(l.label.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
        }
    }
    if text && lines.iter().any(|l| !l.label.is_empty()) {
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

fn x_range(rows: &[TraceRow]) -> (f64, f64) {
    let t0 = rows.first().map_or(0.0, TraceRow::time_s);
    let t1 = rows.last().map_or(1.0, TraceRow::time_s);
    if t1 - t0 < 1e-9 {
        (t0, t0 + 1.0)
    } else {
        (t0, t1)
    }
}

fn draw_png(
    path: &Path,
    size: (u32, u32),
    f: impl FnOnce(&DrawingArea<BitMapBackend<'_>, Shift>) -> DrawResult,
) -> DrawResult {
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    f(&root)?;
    root.present().map_err(err)
}

fn title(summary: &Summary, what: &str) -> String {
    format!("{}: {what}", summary.scenario)
}

fn speed_png(path: &Path, rows: &[TraceRow], s: &Summary, text: bool) -> DrawResult {
    let lines = [
        line("target", ORANGE, series(rows, TraceRow::target_speed_kmh)),
        line("vehicle", BLUE_, series(rows, TraceRow::speed_kmh)),
    ];
    let cap = title(s, "vehicle speed vs target");
    draw_png(path, (1280, 720), |a| panel(a, Some(&cap), "speed [km/h]", x_range(rows), None, &lines, text))
}

fn pedals_png(path: &Path, rows: &[TraceRow], s: &Summary, text: bool) -> DrawResult {
    let lines = [
        line("throttle", GREEN_, series(rows, TraceRow::throttle_pct)),
        line("brake", RED_, series(rows, TraceRow::brake_pct)),
    ];
    let cap = title(s, "driver pedals");
    draw_png(path, (1280, 720), |a| {
        panel(a, Some(&cap), "pedal [%]", x_range(rows), Some((-2.0, 105.0)), &lines, text)
    })
}

fn torque_png(path: &Path, rows: &[TraceRow], s: &Summary, text: bool) -> DrawResult {
    let motor = [
        Line { dashed: true, ..line("request", GREY, series(rows, TraceRow::torque_req_nm)) },
        line("drive (actual)", BLUE_, series(rows, TraceRow::torque_drive_nm)),
        // Regen drawn negative, in the request's sign convention.
        line("regen (actual)", GREEN_, series(rows, |r| r.torque_regen_nm().map(|t| -t))),
    ];
    let hyd = [
        Line { dashed: true, ..line("request", GREY, series(rows, TraceRow::hyd_brake_req_nm)) },
        line("hydraulic (actual)", RED_, series(rows, TraceRow::hyd_brake_nm)),
    ];
    let cap_m = title(s, "torque split: motor (shaft)");
    let cap_h = title(s, "torque split: hydraulic brake (sum at the wheels)");
    let xr = x_range(rows);
    draw_png(path, (1280, 960), |a| {
        let panes = a.split_evenly((2, 1));
        let (Some(top), Some(bottom)) = (panes.first(), panes.get(1)) else { return Err("layout".into()) };
        panel(top, Some(&cap_m), "motor shaft torque [Nm]", xr, None, &motor, text)?;
        panel(bottom, Some(&cap_h), "wheel torque [Nm]", xr, None, &hyd, text)
    })
}

fn battery_png(path: &Path, rows: &[TraceRow], s: &Summary, text: bool) -> DrawResult {
    let v = [line("pack voltage", PURPLE, series(rows, TraceRow::pack_voltage_v))];
    let i = [line("pack current (+ discharge)", RED_, series(rows, TraceRow::pack_current_a))];
    let soc = [line("SOC", GREEN_, series(rows, TraceRow::soc_pct))];
    let cap = title(s, "battery");
    let xr = x_range(rows);
    draw_png(path, (1280, 1080), |a| {
        let panes = a.split_evenly((3, 1));
        let (Some(p0), Some(p1), Some(p2)) = (panes.first(), panes.get(1), panes.get(2)) else {
            return Err("layout".into());
        };
        panel(p0, Some(&cap), "voltage [V]", xr, None, &v, text)?;
        panel(p1, None, "current [A]", xr, None, &i, text)?;
        panel(p2, None, "SOC [%]", xr, None, &soc, text)
    })
}

fn secs(t: f64) -> String {
    format!("{} s", MetricValue::Number(t))
}

fn accel_png(path: &Path, rows: &[TraceRow], s: &Summary, text: bool) -> DrawResult {
    let speed = series(rows, TraceRow::speed_kmh);
    let xr = x_range(rows);
    let (_, y_top) = y_span(&[line("", BLUE_, speed.clone())]);
    let y_top = y_top.max(s.target_kmh.unwrap_or(0.0) * 1.08).max(10.0);
    let vertical = |t: f64| vec![(t, 0.0), (t, y_top)];
    let horizontal = |v: f64| vec![(xr.0, v), (xr.1, v)];
    let mut lines = vec![line("speed", BLUE_, speed)];
    if let Some(target) = s.target_kmh {
        let label = match s.t_target_s {
            Some(t) => format!("target {target} km/h, reached at {}", secs(t)),
            None => format!("target {target} km/h, not reached"),
        };
        lines.push(Line { dashed: true, ..line(&label, ORANGE, horizontal(target)) });
        if let Some(t) = s.t_target_s {
            lines.push(Line { dashed: true, ..line("", ORANGE, vertical(t)) });
        }
    }
    for (v, t, color) in [(50.0, s.t_0_50_s, GREEN_), (100.0, s.t_0_100_s, PURPLE)] {
        if let Some(t) = t {
            let label = format!("t(0-{v}) = {}", secs(t));
            lines.push(Line { dashed: true, ..line(&label, color, vertical(t)) });
            lines.push(Line { dashed: true, ..line("", color, vec![(xr.0, v), (t, v)]) });
        }
    }
    if let Some(v) = s.v_max_kmh {
        lines.push(Line {
            dashed: true,
            ..line(&format!("v_max = {} km/h", MetricValue::Number(v)), RED_, horizontal(v))
        });
    }
    let cap = title(s, "acceleration");
    draw_png(path, (1280, 720), |a| {
        panel(a, Some(&cap), "speed [km/h]", xr, Some((0.0, y_top)), &lines, text)
    })
}

type Plotter = fn(&Path, &[TraceRow], &Summary, bool) -> DrawResult;

/// Every plot a run can have: name (file stem) and drawing function.
const PLOTS: [(&str, Plotter); 5] = [
    ("speed", speed_png),
    ("pedals", pedals_png),
    ("torque", torque_png),
    ("battery", battery_png),
    // Only for scenarios with a target speed.
    ("accel", accel_png),
];

/// The file names of every plot a run can have (`speed.png`, ...).
pub fn file_names() -> impl Iterator<Item = String> {
    PLOTS.iter().map(|(name, _)| format!("{name}.png"))
}

/// The plots for a summary: name (file stem) and drawing function.
fn plan(summary: &Summary) -> Vec<(&'static str, Plotter)> {
    PLOTS.iter().filter(|(name, _)| *name != "accel" || summary.target_kmh.is_some()).copied().collect()
}

/// Result of drawing the plots.
#[derive(Debug, Clone, Default)]
pub struct Plots {
    /// Written files: plot name and path.
    pub written: Vec<(&'static str, PathBuf)>,
    /// Plots that failed, with the reason (the rest are still written).
    pub failed: Vec<(&'static str, String)>,
    /// Whether the plots have text (a font was found).
    pub text: bool,
}

/// Draws every plot into `dir` (`speed.png`, `pedals.png`, `torque.png`,
/// `battery.png`, and `accel.png` when the scenario has a target speed).
/// `text: None` looks for a font; `Some(false)` draws without text.
pub fn write_plots(dir: &Path, rows: &[TraceRow], summary: &Summary, text: Option<bool>) -> Plots {
    let text = text != Some(false) && text_available();
    let mut out = Plots { text, ..Plots::default() };
    if rows.is_empty() {
        return out;
    }
    for (name, draw) in plan(summary) {
        let path = dir.join(format!("{name}.png"));
        match draw(&path, rows, summary, text) {
            Ok(()) => out.written.push((name, path)),
            Err(e) => {
                tracing::warn!(plot = name, error = %e, "plot not written");
                let _ = std::fs::remove_file(&path);
                out.failed.push((name, e));
            }
        }
    }
    out
}

/// Two runs' series of one signal on one chart (`evsil compare`): A solid
/// blue, B orange; series are (time s, value) and reduced by the caller.
pub fn overlay_png(
    path: &Path,
    caption: &str,
    y_desc: &str,
    a: (&str, Vec<(f64, f64)>),
    b: (&str, Vec<(f64, f64)>),
    text: Option<bool>,
) -> Result<(), String> {
    let text = text != Some(false) && text_available();
    let t = |v: &[(f64, f64)], last: bool| if last { v.last().map(|p| p.0) } else { v.first().map(|p| p.0) };
    let t0 = t(&a.1, false).into_iter().chain(t(&b.1, false)).fold(f64::INFINITY, f64::min);
    let t1 = t(&a.1, true).into_iter().chain(t(&b.1, true)).fold(f64::NEG_INFINITY, f64::max);
    let x = if t0.is_finite() && t1 > t0 { (t0, t1) } else { (0.0, 1.0) };
    let lines = [line(a.0, BLUE_, a.1), Line { dashed: true, ..line(b.0, ORANGE, b.1) }];
    draw_png(path, (1200, 500), |root| panel(root, Some(caption), y_desc, x, None, &lines, text))
}

/// One point of a one-dimensional sweep (`evsil sweep`): the swept value and
/// the two metrics its plot shows (None: the point did not run).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SweepPoint {
    /// The swept value.
    pub x: f64,
    /// `speed_rms_error_kmh` of the point's summary.
    pub speed_rms_error_kmh: Option<f64>,
    /// `consumption_kwh_per_100km` of the point's summary.
    pub consumption_kwh_per_100km: Option<f64>,
}

/// `sweep.png` of `evsil sweep`: speed RMS error and consumption against a
/// numeric swept value `x_key`, two panels, one marker per point (a log x
/// axis when the values span 50x or more). Ok(false): nothing to draw.
pub fn sweep_1d(path: &Path, name: &str, x_key: &str, points: &[SweepPoint]) -> Result<bool, String> {
    let xs: Vec<f64> = points.iter().map(|p| p.x).collect();
    let series = |get: fn(&SweepPoint) -> Option<f64>| -> Vec<(f64, f64)> {
        let mut pts: Vec<(f64, f64)> = points
            .iter()
            .filter_map(|p| get(p).map(|y| (p.x, y)))
            .filter(|(x, y)| x.is_finite() && y.is_finite())
            .collect();
        pts.sort_by(|a, b| a.0.total_cmp(&b.0));
        pts
    };
    let rms = series(|p| p.speed_rms_error_kmh);
    let cons = series(|p| p.consumption_kwh_per_100km);
    if rms.is_empty() && cons.is_empty() {
        return Ok(false);
    }
    let (lo, hi) = xs.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
    // Calibration values often span decades (Kp 0.01 to 5): a log axis then.
    let log_x = lo > 0.0 && hi / lo >= 50.0;
    let text = text_available();
    let font = FONT;
    let root = BitMapBackend::new(path, (1280, 900)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let panels = root.split_evenly((2, 1));
    let specs = [
        (&rms, "speed RMS error [km/h]", RGBColor(214, 39, 40)),
        (&cons, "consumption [kWh/100 km]", RGBColor(31, 119, 180)),
    ];
    for (i, (area, (pts, y_desc, color))) in panels.iter().zip(specs).enumerate() {
        let (y0, y1) =
            pts.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &(_, y)| (a.min(y), b.max(y)));
        let (y0, y1) = if !(y0.is_finite() && y1.is_finite()) {
            (0.0, 1.0)
        } else if y1 - y0 < 1e-9 {
            (y0 - 1.0, y1 + 1.0)
        } else {
            let pad = (y1 - y0) * 0.08;
            (y0 - pad, y1 + pad)
        };
        let mut b = ChartBuilder::on(area);
        b.margin(14);
        if text {
            if i == 0 {
                b.caption(format!("{name}: sweep of {x_key}"), (font, 22));
            }
            b.x_label_area_size(42).y_label_area_size(80);
        } else {
            b.x_label_area_size(4).y_label_area_size(4);
        }
        let style = color.stroke_width(2);
        let x_desc = x_key.to_string();
        macro_rules! draw {
            ($chart:expr) => {{
                let mut chart = $chart;
                let mut mesh = chart.configure_mesh();
                if text {
                    mesh.x_desc(x_desc.as_str())
                        .y_desc(y_desc)
                        .label_style((font, 14))
                        .axis_desc_style((font, 15));
                } else {
                    mesh.x_labels(0).y_labels(0);
                }
                mesh.light_line_style(RGBColor(235, 235, 235)).draw().map_err(|e| e.to_string())?;
                chart.draw_series(LineSeries::new(pts.iter().copied(), style)).map_err(|e| e.to_string())?;
                chart
                    .draw_series(pts.iter().map(|&p| Circle::new(p, 5, color.filled())))
                    .map_err(|e| e.to_string())?;
            }};
        }
        let (x0, x1) = if hi - lo < 1e-12 { (lo - 1.0, hi + 1.0) } else { (lo, hi) };
        if log_x {
            draw!(b
                .build_cartesian_2d((x0 * 0.8..x1 * 1.25).log_scale(), y0..y1)
                .map_err(|e| e.to_string())?);
        } else {
            let pad = (x1 - x0) * 0.04;
            draw!(b.build_cartesian_2d(x0 - pad..x1 + pad, y0..y1).map_err(|e| e.to_string())?);
        }
    }
    root.present().map_err(|e| e.to_string())?;
    Ok(true)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows(n: u32) -> Vec<TraceRow> {
        (0..n)
            .map(|k| {
                let mut r = TraceRow { tick: k, known: 0xFF, received: 0xFF, ..Default::default() };
                // A spike at one tick: the reduction must keep it.
                r.plant.vehicle_speed = if k == 777_777 { 20_000 } else { (k % 5000) as i16 };
                r
            })
            .collect()
    }

    #[test]
    fn reduction_keeps_extremes_and_bounds_points() {
        let rs = rows(1_000_000);
        let pts = series(&rs, TraceRow::speed_kmh);
        assert!(pts.len() <= MAX_POINTS, "{} points", pts.len());
        let max = pts.iter().map(|p| p.1).fold(f64::MIN, f64::max);
        assert_eq!(max, 200.0);
        let spike = pts.iter().find(|p| p.1 == 200.0).map(|p| p.0);
        assert_eq!(spike, Some(7777.77));
        assert!(pts.windows(2).all(|w| w[0].0 <= w[1].0), "time order");
        let min = pts.iter().map(|p| p.1).fold(f64::MAX, f64::min);
        assert_eq!(min, 0.0);
        // Short traces are kept whole.
        assert_eq!(series(&rows(10), TraceRow::speed_kmh).len(), 10);
    }

    /// Draws `text` in the plots' font; the number of dark pixels.
    fn ink(text: &str) -> Result<usize, String> {
        let (w, h) = (240u32, 40u32);
        let mut buf = vec![255u8; (w * h * 3) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
            root.draw_text(text, &TextStyle::from((FONT, 20).into_font()).color(&BLACK), (4, 8))
                .map_err(err)?;
            root.present().map_err(err)?;
        }
        Ok(buf.chunks(3).filter(|px| px.iter().all(|&c| c < 128)).count())
    }

    #[test]
    fn the_embedded_font_gives_the_plots_text_without_any_font_file() -> Result<(), String> {
        // A TrueType file (sfnt version 1.0) of DejaVu Sans's size, in the binary.
        assert!(embedded_font().starts_with(&[0, 1, 0, 0]) && embedded_font().len() > 500_000);
        assert_eq!(register_font(None), FontSource::Embedded);
        assert!(ink("0-100 km/h in 7.40 s")? > 100, "no text drawn");
        assert!(text_available());
        Ok(())
    }

    #[test]
    fn evsil_font_is_used_and_a_bad_one_falls_back_to_the_embedded_font() -> Result<(), String> {
        let dir = std::env::temp_dir().join(format!("evsil-font-{}", std::process::id()));
        std::fs::create_dir_all(&dir).map_err(err)?;
        let good = dir.join("copy.ttf");
        std::fs::write(&good, embedded_font()).map_err(err)?;
        assert_eq!(register_font(Some(&good)), FontSource::File(good.clone()));
        let garbage = dir.join("garbage.ttf");
        std::fs::write(&garbage, b"not a font").map_err(err)?;
        assert_eq!(register_font(Some(&garbage)), FontSource::Embedded);
        assert_eq!(register_font(Some(&dir.join("missing.ttf"))), FontSource::Embedded);
        assert!(ink("SOC 90 %")? > 50, "no text drawn after the fallback");
        std::fs::remove_dir_all(&dir).map_err(err)
    }
}
