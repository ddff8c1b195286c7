//! JUnit XML: the test report CI servers read (GitLab's `artifacts:reports:
//! junit`, Jenkins' junit step, GitHub test-reporter actions), so that a run
//! or a sweep gating a change shows there as test cases, with the failed
//! criteria as the failure message.
//!
//! One `<testcase>` per run (a run of `evsil run`, a point of a sweep or a
//! scenario of a suite):
//!
//! * passed: its scenario's criteria held;
//! * `<failure type="criteria">`: it ran to its end and a criterion failed
//!   (the message lists the failed ones, the text every verdict);
//! * `<error type="run">`: it did not run or did not finish (a bad point, a
//!   node that died, an interruption), the message says why.
//!
//! Built from a run's verdicts ([`Verdict`], also as read back from a Ray
//! worker's `summary.json` by [`Verdict::from_json`]). The schema is the one
//! those tools share (Jenkins' `junit-10.xsd` and the Ant task's): a
//! `<testsuites>` of one `<testsuite>`.

use crate::criteria::Verdict;
use std::fmt::Write;

/// What became of one case.
#[derive(Debug, Clone, PartialEq)]
pub enum CaseOutcome {
    /// Ran; every criterion held.
    Passed,
    /// Ran to its end; some criterion failed.
    Failed {
        /// The failed criteria, `; ` joined.
        message: String,
        /// Every verdict, one per line.
        detail: String,
    },
    /// Did not run or did not finish.
    Error {
        /// Why.
        message: String,
    },
}

/// One test case: a run.
#[derive(Debug, Clone, PartialEq)]
pub struct Case {
    /// The group the CI server files it under (`evsil.nedc`).
    pub class: String,
    /// The case (a sweep point's label; a run's scenario and its --set).
    pub name: String,
    /// Wall time, s.
    pub time_s: f64,
    /// The verdict.
    pub outcome: CaseOutcome,
    /// Shown with the case (`<system-out>`): where its files are.
    pub out: String,
}

impl Case {
    /// A case from a run's verdicts (its summary's `criteria` and `pass`)
    /// or, when the run did not happen or did not finish, why (`failure`).
    pub fn of_run(class: String, name: String, time_s: f64, run: Result<(&[Verdict], bool), &str>) -> Self {
        let outcome = match run {
            Err(why) => CaseOutcome::Error { message: why.to_string() },
            Ok((_, true)) => CaseOutcome::Passed,
            Ok((all, false)) => failed(all),
        };
        Self { class, name, time_s, outcome, out: String::new() }
    }

    /// With `<system-out>` text.
    pub fn with_out(mut self, out: String) -> Self {
        self.out = out;
        self
    }
}

/// A run that did not pass: the failed verdicts are the message.
fn failed(all: &[Verdict]) -> CaseOutcome {
    let message = crate::criteria::failed_line(all)
        .unwrap_or_else(|| "the run did not pass (summary.json: \"pass\": false)".to_string());
    let detail = all.iter().map(|v| format!("[{}] {v}\n", if v.pass { "pass" } else { "FAIL" })).collect();
    CaseOutcome::Failed { message, detail }
}

/// The report of `cases` as one suite named `suite`, whose time is the sum
/// of the cases' (see [`to_xml_timed`] for cases that ran side by side).
pub fn to_xml(suite: &str, cases: &[Case]) -> String {
    to_xml_timed(suite, cases, cases.iter().map(|c| c.time_s).sum())
}

/// As [`to_xml`], with the suite's own wall time `time_s` (a sweep's points
/// run on several cores at once: their sum is not how long it took).
pub fn to_xml_timed(suite: &str, cases: &[Case], time: f64) -> String {
    let failures = cases.iter().filter(|c| matches!(c.outcome, CaseOutcome::Failed { .. })).count();
    let errors = cases.iter().filter(|c| matches!(c.outcome, CaseOutcome::Error { .. })).count();
    let counts = format!(
        "tests=\"{}\" failures=\"{failures}\" errors=\"{errors}\" time=\"{}\"",
        cases.len(),
        seconds(time)
    );
    let mut x = String::from("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
    let _ = writeln!(x, "<testsuites name=\"{}\" {counts}>", attr(suite));
    let _ = writeln!(x, "  <testsuite name=\"{}\" {counts} skipped=\"0\">", attr(suite));
    for c in cases {
        let _ = write!(
            x,
            "    <testcase classname=\"{}\" name=\"{}\" time=\"{}\"",
            attr(&c.class),
            attr(&c.name),
            seconds(c.time_s)
        );
        if c.outcome == CaseOutcome::Passed && c.out.is_empty() {
            x.push_str("/>\n");
            continue;
        }
        x.push_str(">\n");
        match &c.outcome {
            CaseOutcome::Passed => {}
            CaseOutcome::Failed { message, detail } => {
                let _ = writeln!(
                    x,
                    "      <failure type=\"criteria\" message=\"{}\">{}</failure>",
                    attr(message),
                    text(detail)
                );
            }
            CaseOutcome::Error { message } => {
                let _ = writeln!(x, "      <error type=\"run\" message=\"{}\"/>", attr(message));
            }
        }
        if !c.out.is_empty() {
            let _ = writeln!(x, "      <system-out>{}</system-out>", text(&c.out));
        }
        x.push_str("    </testcase>\n");
    }
    x.push_str("  </testsuite>\n</testsuites>\n");
    x
}

/// Seconds with millisecond resolution; 0 for what is not a time.
fn seconds(s: f64) -> String {
    format!("{:.3}", if s.is_finite() && s > 0.0 { s } else { 0.0 })
}

/// Text content: `&`, `<`, `>` escaped; characters XML 1.0 cannot hold
/// (control characters other than tab and line ends) dropped, as an
/// error message from a crashed peer may carry them.
fn text(s: &str) -> String {
    escape(s, false)
}

/// An attribute value: as [`text`], and quotes and line ends as references.
fn attr(s: &str) -> String {
    escape(s, true)
}

fn escape(s: &str, attribute: bool) -> String {
    let mut out = String::with_capacity(s.len());
    for ch in s.chars() {
        match ch {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' if attribute => out.push_str("&quot;"),
            '\n' if attribute => out.push_str("&#10;"),
            '\r' if attribute => out.push_str("&#13;"),
            '\t' if attribute => out.push_str("&#9;"),
            '\t' | '\n' | '\r' => out.push(ch),
            c if (c as u32) < 0x20 || c == '\u{FFFE}' || c == '\u{FFFF}' => {}
            c => out.push(c),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn verdicts(v: serde_json::Value) -> Vec<Verdict> {
        v.as_array().map(|a| a.iter().filter_map(Verdict::from_json).collect()).unwrap_or_default()
    }

    fn case(run: Result<(&[Verdict], bool), &str>) -> Case {
        Case::of_run("evsil.nedc".into(), "nedc".into(), 1.5, run)
    }

    #[test]
    fn failed_criteria_are_the_message_and_every_verdict_the_text() {
        let all = verdicts(json!([
            {"metric": "log_complete", "value": true, "limit": {"equals": true}, "pass": true},
            {"metric": "speed_rms_error_kmh", "value": 1.25, "limit": {"max": 1.0}, "pass": false},
        ]));
        let c = case(Ok((&all, false)));
        let CaseOutcome::Failed { message, detail } = &c.outcome else { panic!("{c:?}") };
        assert_eq!(message, "1 of 2 criteria failed: speed_rms_error_kmh = 1.25 (wanted <= 1)");
        assert_eq!(
            detail,
            "[pass] log_complete = true (wanted = true)\n[FAIL] speed_rms_error_kmh = 1.25 (wanted <= 1)\n"
        );
        let x = to_xml("evsil run nedc", &[c]);
        assert!(x.contains("tests=\"1\" failures=\"1\" errors=\"0\" time=\"1.500\""), "{x}");
        assert!(
            x.contains("<failure type=\"criteria\" message=\"1 of 2 criteria failed: speed_rms_error_kmh = 1.25 (wanted &lt;= 1)\">"),
            "{x}"
        );
    }

    #[test]
    fn a_run_that_did_not_finish_is_an_error_and_a_passed_one_is_empty() {
        assert_eq!(case(Ok((&[], true))).outcome, CaseOutcome::Passed);
        assert_eq!(
            case(Err("the plant process died")).outcome,
            CaseOutcome::Error { message: "the plant process died".into() }
        );
        let CaseOutcome::Failed { message, .. } = case(Ok((&[], false))).outcome else { panic!() };
        assert!(message.contains("did not pass"), "{message}");
        let x = to_xml("s", &[case(Ok((&[], true))), case(Err("x"))]);
        assert!(x.contains("<testcase classname=\"evsil.nedc\" name=\"nedc\" time=\"1.500\"/>"), "{x}");
        assert!(x.contains("tests=\"2\" failures=\"0\" errors=\"1\" time=\"3.000\""), "{x}");
    }

    #[test]
    fn markup_and_control_characters_cannot_break_the_document() {
        let c = Case::of_run(
            "a\"<b>&".into(),
            "x\ny".into(),
            f64::NAN,
            Err("peer said \u{1b}[31m<bad> & \"worse\"\u{0}"),
        )
        .with_out("dir <x> & \u{7}".into());
        let x = to_xml("s", &[c]);
        assert!(x.contains("classname=\"a&quot;&lt;b&gt;&amp;\" name=\"x&#10;y\" time=\"0.000\""), "{x}");
        assert!(x.contains("message=\"peer said [31m&lt;bad&gt; &amp; &quot;worse&quot;\""), "{x}");
        assert!(x.contains("<system-out>dir &lt;x&gt; &amp; </system-out>"), "{x}");
        assert!(!x.chars().any(|c| (c as u32) < 0x20 && !matches!(c, '\n' | '\t' | '\r')));
    }

    #[test]
    fn verdicts_read_back_from_json_are_the_runs_and_unknown_ones_are_left_out() {
        let all = verdicts(json!([
            {"metric": "from_a_newer_build", "value": 1, "limit": {"max": 0}, "pass": false},
            {"metric": "soc_end", "value": null, "limit": {"min": 10.0, "max": 90.0}, "pass": false},
        ]));
        assert_eq!(all.len(), 1);
        assert_eq!(all[0].to_string(), "soc_end = null (wanted 10 .. 90)");
    }
}
