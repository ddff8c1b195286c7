//! The run's log: every frame into `bus.log` and, in the same order, into the
//! trace the report is made of.
//!
//! Both ways of running write through it: in process ([`crate::inproc`]) and
//! the recorder of a two-process run ([`crate::record`]). The report used to
//! read `bus.log` back after the run, which cost about a third of an
//! in-process run (parsing 1.8 million candump lines for CLTC-P); the trace
//! built here is the one that reading would give, frame for frame, because
//! both go through [`TraceBuilder::push_logged`] with the frames as written
//! (the test below writes a log, reads it back with
//! [`evsil_report::read_log`] and compares the two traces).

use evsil_dbc::log::candump::Writer;
use evsil_dbc::{CanFrame, Timestamp};
use evsil_node::protocol::Session;
use evsil_report::{Trace, TraceBuilder};
use std::fs::File;
use std::io;
use std::path::Path;

/// The name of a run directory's log.
pub const BUS_LOG: &str = "bus.log";

/// `bus.log` being written, and the trace of what has been written to it.
pub struct RunLog {
    /// None: the run keeps no bus.log ([`crate::Keep::Summary`]); the trace is built all the same.
    writer: Option<Writer<File>>,
    trace: TraceBuilder,
    written: u64,
}

impl RunLog {
    /// Creates (or truncates) the log at `path`, or writes none (`None`);
    /// `session` is the run's (its `SIL_Tick`s cut the trace into ticks).
    pub fn create(path: Option<&Path>, session: Session) -> io::Result<Self> {
        let writer = path.map(Writer::create).transpose()?;
        Ok(Self { writer, trace: TraceBuilder::new().session(Some(session)), written: 0 })
    }

    /// Appends one frame to the log and, once written, to the trace.
    pub fn write(&mut self, timestamp: Timestamp, interface: &str, frame: &CanFrame) -> io::Result<()> {
        if let Some(w) = self.writer.as_mut() {
            w.write(timestamp, interface, frame)?;
        }
        self.trace.push_logged(interface, frame);
        self.written += 1;
        Ok(())
    }

    /// Frames logged so far (into the trace, and into bus.log if there is one).
    pub fn frames_written(&self) -> u64 {
        self.written
    }

    /// Flushes and closes the log; the trace of everything written.
    pub fn finish(self) -> io::Result<Trace> {
        if let Some(w) = self.writer {
            w.finish()?;
        }
        Ok(self.trace.finish())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use evsil_dbc::msg::{defs, EscState, SilTick};
    use evsil_dbc::Message;
    use evsil_node::protocol::order::FOREIGN_CHANNEL;

    type TestResult = Result<(), Box<dyn std::error::Error>>;

    /// A real in-process run's frames, with what a recorder also logs: a
    /// foreign sender's frames, a corrupted frame, a frame of another
    /// session's tick, a frame outside the DBC.
    fn frames(session: Session) -> Result<Vec<(String, CanFrame)>, Box<dyn std::error::Error>> {
        let nodes = evsil_scenario::NodeSource::defaults();
        let (mut vcu, mut plant) = (nodes.vcu()?, nodes.plant(Some(3.0))?);
        let mut out = Vec::new();
        let mut k = 0u32;
        evsil_node::inproc::run_pair(&mut plant, &mut vcu, None, session, |f| {
            out.push(("vcan0".to_string(), *f));
            k += 1;
            if k.is_multiple_of(97) {
                let mut bad = *f;
                if let Some(b) = bad.data_mut().first_mut() {
                    *b ^= 0x5A;
                }
                out.push(("vcan0".to_string(), bad));
            }
            if k.is_multiple_of(101) {
                out.push((FOREIGN_CHANNEL.to_string(), *f));
            }
        });
        let other = SilTick { tick_index: 7, tick_session: session.0.wrapping_add(1), ..Default::default() };
        out.insert(500, ("vcan0".to_string(), other.encode()?));
        out.insert(
            800,
            ("vcan0".to_string(), CanFrame::new(evsil_dbc::CanId::standard_const(0x5AB), &[1, 2])?),
        );
        let esc = EscState { vehicle_speed: 12.5, ..Default::default() };
        out.insert(900, (FOREIGN_CHANNEL.to_string(), esc.encode()?));
        assert!(out.iter().any(|(_, f)| f.id() == defs::SIL_TICK.id));
        Ok(out)
    }

    #[test]
    fn the_trace_written_is_the_trace_read_back() -> TestResult {
        let dir = std::env::temp_dir().join(format!("evsil-runlog-{}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        let path = dir.join("bus.log");
        let session = Session(0x1234);
        let frames = frames(session)?;
        let mut log = RunLog::create(Some(&path), session)?;
        for (i, (iface, f)) in frames.iter().enumerate() {
            log.write(Timestamp(1_000_000_000 + i as u64 * 1000), iface, f)?;
        }
        assert_eq!(log.frames_written(), frames.len() as u64);
        let written = log.finish()?;
        let read = evsil_report::read_log(&path, Some(session))?;
        std::fs::remove_dir_all(&dir)?;
        assert!(read.notes.is_empty(), "{:?}", read.notes);
        assert!(written.rows.len() > 250, "{} rows", written.rows.len());
        assert!(written.frames.outside_run >= 3, "{:?}", written.frames);
        assert!(
            written.frames.e2e_invalid.plant + written.frames.e2e_invalid.vcu > 0,
            "{:?}",
            written.frames
        );
        assert!(written.frames.foreign > 0, "{:?}", written.frames);
        // Debug text: NaN columns compare equal as text, and every field is in it.
        assert_eq!(format!("{written:?}"), format!("{:?}", read.trace));
        // Without a file (--keep summary): the same trace, the same count.
        let mut bare = RunLog::create(None, session)?;
        for (i, (iface, f)) in frames.iter().enumerate() {
            bare.write(Timestamp(i as u64), iface, f)?;
        }
        assert_eq!(bare.frames_written(), frames.len() as u64);
        assert_eq!(format!("{:?}", bare.finish()?), format!("{written:?}"));
        Ok(())
    }
}
