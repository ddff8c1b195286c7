//! `report.md`: the run at a glance, for people (summary.json is for machines).

use super::criteria::{MetricValue, METRICS};
use super::meta::{PerSide, Percentiles, Side};
use super::summary::Summary;
use std::fmt::Write;

fn opt_count(v: Option<u64>) -> String {
    v.map_or_else(|| "n/a".to_string(), |n| n.to_string())
}

fn jitter(p: Option<Percentiles>) -> String {
    p.map_or_else(
        || "n/a".to_string(),
        |p| {
            let n = |x: f64| MetricValue::Number(x).to_string();
            format!("{} / {} / {}", n(p.p50), n(p.p99), n(p.max))
        },
    )
}

/// Escapes the characters that would break a table cell.
fn cell(s: &str) -> String {
    s.replace('|', "\\|").replace('\n', " ")
}

/// The Markdown text. `plots` are (name, file name) of the plots that exist;
/// `notes` are shown in the order given.
pub fn render(summary: &Summary, plots: &[(&str, String)], notes: &[String]) -> String {
    let mut md = String::new();
    let s = summary;
    let _ = writeln!(md, "# Run report: {}\n", s.scenario);
    let kind = if s.kind.is_empty() { String::new() } else { format!(" ({})", s.kind) };
    let by = s.evsil.as_ref().map_or_else(String::new, |b| format!(", evsil {b}"));
    let _ = writeln!(md, "Scenario **{}**{kind}, mode **{}**, bus `{}`{by}.\n", s.scenario, s.mode, s.bus);
    let theirs: Vec<String> = [("VCU", &s.under_test.vcu), ("plant", &s.under_test.plant)]
        .iter()
        .filter_map(|(side, c)| c.as_ref().map(|c| format!("{side} `{c}`")))
        .collect();
    if !theirs.is_empty() {
        let _ = writeln!(md, "Under test: {} (not evsil's own).\n", theirs.join(", "));
    }
    let passed = s.criteria.iter().filter(|v| v.pass).count();
    if let Some(why) = &s.failure {
        // A run that did not complete never passes, whatever its criteria say.
        let verdict = if s.interrupted { "INTERRUPTED" } else { "FAIL" };
        let criteria = if s.criteria.is_empty() {
            String::new()
        } else {
            format!(" ({passed} of {} criteria met by what was recorded)", s.criteria.len())
        };
        let _ = writeln!(md, "Result: **{verdict}**, the run did not complete{criteria}.\n");
        let mut lines = why.lines();
        let _ = writeln!(md, "Why: {}\n", cell(lines.next().unwrap_or_default()));
        let rest: Vec<&str> = lines.collect();
        if !rest.is_empty() {
            // An indented block: the text as it was, whatever it holds.
            for l in rest {
                let _ = writeln!(md, "    {l}");
            }
            md.push('\n');
        }
    } else if s.criteria.is_empty() {
        let _ = writeln!(md, "Result: **no pass criteria** set by the scenario.\n");
    } else {
        let verdict = if s.pass { "PASS" } else { "FAIL" };
        let _ = writeln!(md, "Result: **{verdict}** ({passed} of {} criteria passed).\n", s.criteria.len());
    }

    let _ = writeln!(md, "## Summary\n\n| metric | value | unit |\n|---|---:|---|");
    for m in METRICS.iter().filter(|m| !m.name.contains('.')) {
        let _ = writeln!(md, "| {} | {} | {} |", m.name, (m.get)(s), m.unit);
    }

    if !s.criteria.is_empty() {
        let _ =
            writeln!(md, "\n## Pass criteria\n\n| metric | value | limit | verdict |\n|---|---:|---|---|");
        for v in &s.criteria {
            let verdict = if v.pass { "pass" } else { "**FAIL**" };
            let _ = writeln!(md, "| {} | {} | {} | {verdict} |", v.metric, v.shown_value(), v.limit);
        }
    }

    let _ = writeln!(
        md,
        "\n## Nodes\n\n| node | frames sent | frames logged | E2E rejected | deadline misses | tick lateness p50 / p99 / max [us] |\n|---|---:|---:|---:|---:|---|"
    );
    for side in Side::ALL {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} |",
            side.name(),
            opt_count(*s.frames_sent.get(side)),
            match side {
                Side::Plant => s.frames_logged.plant,
                Side::Vcu => s.frames_logged.vcu,
            },
            opt_count(*s.e2e_rejected.get(side)),
            opt_count(*s.deadline_misses.get(side)),
            jitter(*s.tick_jitter_us.get(side)),
        );
    }
    let _ = writeln!(md, "| other senders | n/a | {} | n/a | n/a | n/a |", s.frames_logged.other);
    for side in Side::ALL {
        if let Some(c) = s.secoc.get(side).filter(|c| c.ok + c.rejected() > 0) {
            let _ = writeln!(
                md,
                "\nSecOC ({}): {} authenticated, {} rejected ({} MAC, {} replay, {} out of window, {} missing \
                 authenticator), {} re-synchronisations.",
                side.name(),
                c.ok,
                c.rejected(),
                c.mac_error,
                c.freshness_replay,
                c.freshness_out_of_window,
                c.missing_authenticator,
                c.resyncs
            );
        }
    }
    for side in Side::ALL {
        if let Some(d) = s.diag.get(side).filter(|d| d.requests + d.transport_errors > 0) {
            let _ = writeln!(
                md,
                "\nDiagnostics ({}): {} requests served, {} responses ({} negative), {} ISO-TP transfers abandoned, \
                 {} ECU resets, {} calibration writes.",
                side.name(),
                d.requests,
                d.responses,
                d.negative_responses,
                d.transport_errors,
                d.ecu_resets,
                d.calibration_writes
            );
        }
    }
    for side in Side::ALL {
        if let Some(faults) = s.fault_memory.get(side).as_ref().filter(|d| !d.is_empty()) {
            let _ = writeln!(md, "\nFault memory ({}) at the end of the run:\n", side.name());
            let _ = writeln!(
                md,
                "| code | fault | first (s) | last (s) | cycles | active |\n|---|---|---|---|---|---|"
            );
            for d in faults {
                let _ = writeln!(
                    md,
                    "| 0x{:04X} | {} | {:.2} | {:.2} | {} | {} |",
                    d.code,
                    d.name,
                    d.first_s,
                    d.last_s,
                    d.count,
                    if d.active { "yes" } else { "no" }
                );
            }
        }
    }
    for side in Side::ALL {
        if let Some(dtcs) = s.dtcs.get(side).as_ref().filter(|d| !d.is_empty()) {
            let _ = writeln!(md, "\nDTCs ({}) a tester would read at the end of the run:\n", side.name());
            let _ = writeln!(
                md,
                "| DTC | meaning | status | failing | confirmed | warning lamp | occurrences |\n|---|---|---|---|---|---|---|"
            );
            let yes = |b: bool| if b { "yes" } else { "no" };
            for d in dtcs {
                let _ = writeln!(
                    md,
                    "| {} | {} | 0x{:02X} | {} | {} | {} | {} |",
                    d.dtc,
                    d.description,
                    d.status,
                    yes(d.test_failed),
                    yes(d.confirmed),
                    yes(d.warning_indicator),
                    d.occurrences
                );
            }
        }
    }
    let p = s.frames_protocol;
    let protocol = if p.hello + p.recorder_acks > 0 {
        format!(
            "; besides, the lockstep protocol's own: {} VCU announcements, {} recorder acks",
            p.hello, p.recorder_acks
        )
    } else {
        String::new()
    };
    let _ = writeln!(
        md,
        "\nFrames in the log: {} ({} undecodable, {} with a wrong E2E CRC{protocol}). Log complete: {}.",
        s.frames_total,
        s.frames_undecodable,
        s.frames_e2e_invalid,
        log_complete(s)
    );
    let dropped = |v: PerSide<Option<u64>>| v.plant.unwrap_or(0) + v.vcu.unwrap_or(0);
    let (outside, foreign, malformed) =
        (s.frames_outside_run, dropped(s.foreign_dropped), dropped(s.bus_malformed));
    if outside + foreign + malformed > 0 {
        let _ = writeln!(
            md,
            "\nNot the run's: {outside} frames of senders outside it in the log (channel `foreign`, not analysed); \
             dropped by the nodes as foreign: plant {}, VCU {}; unreadable datagrams: plant {}, VCU {}.",
            opt_count(s.foreign_dropped.plant),
            opt_count(s.foreign_dropped.vcu),
            opt_count(s.bus_malformed.plant),
            opt_count(s.bus_malformed.vcu),
        );
    }
    if let Some(r) = s.recorder {
        let said: Vec<String> = [
            (r.lost_markers, "tick markers never reached it (their frames are logged with the next tick)"),
            (
                r.reordered_parts,
                "parts of a tick arrived out of the order sent (logged as their senders stamped them)",
            ),
            (r.malformed, "datagrams it could not read"),
        ]
        .into_iter()
        .filter(|&(n, _)| n > 0)
        .map(|(n, what)| format!("{n} {what}"))
        .collect();
        if !said.is_empty() {
            let _ = writeln!(md, "\nThe recorder: {}.", said.join("; "));
        }
    }
    let reordered = dropped(s.peer_reordered);
    if reordered > 0 {
        let _ = writeln!(
            md,
            "\nTicks whose peer frames arrived out of the order sent, put back in it before the tick ran: \
             plant {}, VCU {}.",
            opt_count(s.peer_reordered.plant),
            opt_count(s.peer_reordered.vcu),
        );
    }

    if !plots.is_empty() {
        let _ = writeln!(md, "\n## Plots\n");
        for (name, file) in plots {
            let _ = writeln!(md, "![{name}]({file})\n");
        }
    }

    if !notes.is_empty() {
        let _ = writeln!(md, "\n## Notes\n");
        for n in notes {
            let _ = writeln!(md, "- {}", cell(n));
        }
    }
    md
}

/// The log's completeness as far as it was checked: a node that wrote no
/// report (a user's program) sent an unknown number of frames.
fn log_complete(s: &Summary) -> String {
    let verdict = if s.log_complete { "**yes**" } else { "**no**" };
    let unchecked: Vec<&str> =
        Side::ALL.into_iter().filter(|&side| s.frames_sent.get(side).is_none()).map(Side::name).collect();
    match unchecked.as_slice() {
        [] => verdict.to_string(),
        [one] => format!("{verdict} (the {one}'s frames not checked: it wrote no report)"),
        _ => "**not checked** (no node wrote a report)".to_string(),
    }
}
