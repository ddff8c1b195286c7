//! `evsil tickprobe`: what this machine's timer gives a bare 10 ms tick
//! thread, with the nodes' own clock (`clock_nanosleep(TIMER_ABSTIME)` on
//! CLOCK_MONOTONIC, timer slack 1 ns) and the same `--rt`, but no bus and no
//! model. Run next to a real-time run, it tells a stall of the machine (the
//! probe is late at the same instant) from one of the nodes (it is not).
//!
//! ```text
//! $ evsil tickprobe --seconds 3
//! evsil tickprobe: 300 wake-ups over 3.000 s, 10 ms period, normal scheduling
//!   lateness after each wake-up's deadline: p50 40 us, p99 107 us, max 181 us; 0 deadline misses (ticks a stall skipped)
//!   most late wake-ups, worst first (deadline on CLOCK_MONOTONIC): 181 us at 13716.298694 s, 150 us at 13714.888694 s, ...
//! ```
//!
//! `scripts/bench.sh` runs it beside each real-time benchmark run.

use evsil_node::clock::{monotonic_ns, request_realtime, sleep_until_ns, tighten_timer_slack};
use evsil_node::report::{LateWakeup, UsHistogram, WorstWakeups};
use evsil_node::signals;
use std::process::ExitCode;

/// Arguments of `evsil tickprobe`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// How long to measure, s (SIGTERM or Ctrl-C ends it early).
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Tick period, us (the bench's is 10000).
    #[arg(long, default_value_t = 10_000)]
    period_us: u64,
    /// SCHED_FIFO and locked memory where permitted, as the nodes' --rt.
    #[arg(long)]
    rt: bool,
    /// SCHED_FIFO priority with --rt, 1..=99 (the nodes' tick threads use 50).
    #[arg(long, default_value_t = 50, requires = "rt", value_parser = clap::value_parser!(i32).range(1..=99))]
    rt_priority: i32,
    /// Print the result as one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

/// Runs the probe.
pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    if !(a.seconds.is_finite() && a.seconds > 0.0 && a.seconds <= 86_400.0) {
        anyhow::bail!("--seconds must be in (0, 86400], got {}", a.seconds);
    }
    if !(100..=1_000_000).contains(&a.period_us) {
        anyhow::bail!("--period-us must be between 100 and 1000000, got {}", a.period_us);
    }
    signals::install();
    let slack = tighten_timer_slack();
    let realtime = a.rt.then(|| request_realtime(a.rt_priority));
    let period = a.period_us * 1000;
    let ticks = (a.seconds * 1e9 / period as f64).round().max(1.0) as u64;
    let origin = monotonic_ns() + period;
    let mut lateness = UsHistogram::new();
    let mut worst = WorstWakeups::<5>::default();
    let (mut misses, mut k, mut woken) = (0u64, 0u64, 0u64);
    while k < ticks && !signals::stop_requested() {
        let deadline = origin + k * period;
        sleep_until_ns(deadline);
        let late = monotonic_ns().saturating_sub(deadline);
        worst.record(LateWakeup { tick: k, deadline_ns: deadline, late_us: late as f64 / 1000.0 });
        // Against the wake-up's own deadline, as the real-time shell records it.
        lateness.record_ns(late);
        let skipped = skipped_ticks(late, period, k, ticks);
        misses += skipped;
        woken += 1;
        k += 1 + skipped;
    }
    let rt_status = realtime.map(|(st, guard)| {
        drop(guard);
        st
    });
    let p = lateness.percentiles();
    let worst = worst.to_vec();
    // The grid's time measured: the ticks woken for and those stalls skipped.
    let covered_s = (woken + misses) as f64 * period as f64 / 1e9;
    // A signal ended it before --seconds: said, so a short probe is not read as a full one.
    let interrupted = signals::stop_requested();
    if a.json {
        let out = serde_json::json!({
            "interrupted": interrupted,
            "wakeups": woken,
            "seconds": covered_s,
            "period_us": a.period_us,
            "timer_slack_1ns": slack,
            "rt": rt_status,
            "lateness_us": p,
            "deadline_misses": misses,
            "worst": worst,
        });
        println!("{out}");
        return Ok(status(interrupted));
    }
    let rt = match &rt_status {
        None => "normal scheduling".to_string(),
        Some(st) if st.note.is_empty() => format!("SCHED_FIFO {}, memory locked", a.rt_priority),
        Some(st) => format!("--rt: {}", st.note),
    };
    println!(
        "evsil tickprobe: {woken} wake-ups over {covered_s:.3} s, {} ms period, {rt}{}",
        a.period_us as f64 / 1000.0,
        if interrupted { " (interrupted by a signal before --seconds)" } else { "" }
    );
    if let Some(p) = p {
        // As the nodes measure it: each wake-up against its own deadline (a
        // stall shows in the max as long as it was); the ticks it skipped are
        // deadline misses.
        println!(
            "  lateness after each wake-up's deadline: p50 {:.0} us, p99 {:.0} us, max {:.0} us; {misses} deadline misses (ticks a stall skipped)",
            p.p50, p.p99, p.max
        );
    }
    println!("  {}", worst_line(&worst, period, ticks));
    Ok(status(interrupted))
}

/// The ticks a wake-up `late_ns` late at grid tick `k` skipped, of a grid of
/// `ticks` with `period_ns`: a stall across the grid's end skips only the
/// ticks the grid still had. One count for the deadline misses and for the
/// list of the worst wake-ups, so the two agree.
fn skipped_ticks(late_ns: u64, period_ns: u64, k: u64, ticks: u64) -> u64 {
    (late_ns / period_ns).min(ticks.saturating_sub(k + 1))
}

/// The line of the most late wake-ups, worst first (sorted by lateness, not
/// by time: "latest" read as "most recent"), each with its deadline on
/// CLOCK_MONOTONIC and the ticks it skipped.
fn worst_line(worst: &[LateWakeup], period_ns: u64, ticks: u64) -> String {
    let each: Vec<String> = worst
        .iter()
        .map(|w| {
            // Back to whole ns (late_us is ns / 1000), as the loop counted them.
            let late_ns = (w.late_us * 1000.0).round() as u64;
            let what = match skipped_ticks(late_ns, period_ns, w.tick, ticks) {
                0 => String::new(),
                1 => " (1 tick skipped)".to_string(),
                n => format!(" ({n} ticks skipped)"),
            };
            format!("{:.0} us{what} at {:.6} s", w.late_us, w.deadline_ns as f64 / 1e9)
        })
        .collect();
    format!("most late wake-ups, worst first (deadline on CLOCK_MONOTONIC): {}", each.join(", "))
}

/// Exit 1 for a probe a signal cut short (as an interrupted `evsil run`): its
/// figures cover less than was asked for.
fn status(interrupted: bool) -> ExitCode {
    if interrupted {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PERIOD: u64 = 10_000_000;

    fn wakeup(tick: u64, late_us: f64) -> LateWakeup {
        LateWakeup { tick, deadline_ns: 1_000_000_000 + tick * PERIOD, late_us }
    }

    #[test]
    fn the_list_counts_the_skipped_ticks_as_the_deadline_misses_do() {
        // A grid of 100 ticks: 35 ms late at its last tick skips nothing (the
        // grid is over), at tick 97 the 2 ticks left, mid-grid all 3.
        assert_eq!(skipped_ticks(35_000_000, PERIOD, 99, 100), 0);
        assert_eq!(skipped_ticks(35_000_000, PERIOD, 97, 100), 2);
        assert_eq!(skipped_ticks(35_000_000, PERIOD, 50, 100), 3);
        let line =
            worst_line(&[wakeup(99, 35_000.0), wakeup(97, 35_000.0), wakeup(50, 12_000.4)], PERIOD, 100);
        assert_eq!(
            line,
            "most late wake-ups, worst first (deadline on CLOCK_MONOTONIC): 35000 us at 1.990000 s, \
             35000 us (2 ticks skipped) at 1.970000 s, 12000 us (1 tick skipped) at 1.500000 s"
        );
    }

    #[test]
    fn the_list_says_most_late_not_latest() {
        let line = worst_line(&[wakeup(3, 181.0)], PERIOD, 300);
        assert!(line.starts_with("most late wake-ups, worst first"), "{line}");
        assert!(!line.contains("latest"), "{line}");
    }
}
