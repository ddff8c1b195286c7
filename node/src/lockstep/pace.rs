//! Real-time pacing of a lockstep node while a diagnostic tester talks to it.
//!
//! A tester (udsoncan, can-utils' isotpsend) runs on the wall clock; a
//! lockstep run goes as fast as the nodes can exchange frames, often fifty
//! to a hundred times real time. The diagnostic server's timers run in
//! scenario time (P2, S3, ISO-TP's N_Bs and N_Cr), so at full speed a second
//! of scenario time passes in 10 to 20 ms of wall time and a tester's flow
//! control arrives after the server gave up. While an exchange is going on
//! (a diagnostic frame received or sent in the last [`WINDOW`] of wall time)
//! the node therefore takes at least [`TICK`] of wall time per tick: the
//! tester sees an ECU at its real rate. Without a tester nothing changes.
//!
//! Only a run that accepts testers (`--lockstep-tester`) is paced; such a
//! run is not a pure function of its scenario anyway (docs/diagnostics.md).

use evsil_dbc::isotp::is_diagnostic_id;
use evsil_dbc::{CanFrame, RxFrame, TICK};
use std::time::{Duration, Instant};

/// How long after the latest diagnostic frame the ticks stay paced (wall
/// time): longer than a tester's pause between the requests of one exchange.
pub const WINDOW: Duration = Duration::from_secs(2);

/// The pacing state of one node (wall clock passed in, smoltcp style).
#[derive(Debug, Clone, Default)]
pub struct TesterPace {
    /// Wall time until which ticks are paced.
    until: Option<Instant>,
    /// The tick that opened the current paced stretch and its wall time.
    anchor: Option<(u64, Instant)>,
}

impl TesterPace {
    /// Learns tick `k`'s frames (received `rx`, sent `tx`) at wall time
    /// `now`; returns the wall time the node should wait for before it
    /// sends the tick's frames (None: go on at once).
    pub fn after_tick(&mut self, k: u64, now: Instant, rx: &[RxFrame], tx: &[CanFrame]) -> Option<Instant> {
        let diag =
            rx.iter().any(|f| is_diagnostic_id(f.frame.id())) || tx.iter().any(|f| is_diagnostic_id(f.id()));
        if diag {
            self.until = Some(now + WINDOW);
        }
        if self.until.is_none_or(|u| now >= u) {
            self.until = None;
            self.anchor = None;
            return None;
        }
        let (k0, t0) = *self.anchor.get_or_insert((k, now));
        let due = t0 + TICK * u32::try_from(k.saturating_sub(k0)).unwrap_or(u32::MAX);
        (due > now).then_some(due)
    }

    /// True while ticks are paced.
    pub fn active(&self) -> bool {
        self.until.is_some()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use evsil_dbc::{CanId, Timestamp};

    fn frame(id: u16) -> CanFrame {
        CanFrame::new(CanId::standard(id).expect("11-bit"), &[0x02, 0x3E, 0x00]).expect("3 bytes")
    }

    #[test]
    fn paced_only_while_a_tester_talks() {
        let mut p = TesterPace::default();
        let t = Instant::now();
        let plant = [RxFrame::new(Timestamp(0), frame(0x101))];
        assert_eq!(p.after_tick(0, t, &plant, &[]), None, "no tester: full speed");
        let req = [RxFrame::new(Timestamp(0), frame(0x7E0))];
        // The request's tick opens the stretch; the next ticks are due 10 ms apart.
        assert_eq!(p.after_tick(1, t, &req, &[]), None);
        assert_eq!(p.after_tick(2, t, &[], &[]), Some(t + TICK));
        assert_eq!(p.after_tick(3, t + Duration::from_millis(15), &[], &[frame(0x7E8)]), Some(t + 2 * TICK));
        assert!(p.active());
        // A tick that is already late waits for nothing.
        assert_eq!(p.after_tick(4, t + Duration::from_millis(50), &[], &[]), None);
        // WINDOW after the latest diagnostic frame: full speed again.
        let later = t + Duration::from_millis(15) + WINDOW;
        assert_eq!(p.after_tick(5, later, &[], &[]), None);
        assert!(!p.active());
    }
}
