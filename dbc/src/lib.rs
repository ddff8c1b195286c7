//! # evsil-dbc: the vehicle network
//!
//! The DBC file (`dbc/evsil.dbc`) is the single source of truth for frames.
//! At build time `build.rs` generates from it:
//!
//! * [`msg`]: one typed struct per message (`msg::VcuMotorCmd`, `msg::McuState`, ...)
//!   implementing [`Message`], with physical values in their DBC units;
//! * [`msg::val`]: one enum per value table;
//! * [`msg::defs`] and [`msg::MESSAGES`]: the layout tables generic code uses.
//!
//! Around the codecs live the [`e2e`] protection (CRC + alive counter), the
//! [`secoc`] authentication (freshness + truncated AES-CMAC), the
//! [`network`] view (senders, cycle times, bus load), the transports and the
//! CAN log formats.

#![forbid(unsafe_code)]

mod chain;
pub mod dtc;
pub mod e2e;
pub mod frame;
pub mod isotp;
pub mod log;
pub mod network;
pub mod node;
pub mod secoc;
pub mod signal;

/// Typed messages generated from `evsil.dbc`.
#[allow(clippy::all, missing_docs)]
pub mod msg {
    include!(concat!(env!("OUT_DIR"), "/messages.rs"));
}

pub use chain::error_chain;
pub use dtc::{Dtc, DtcRecord};
pub use frame::{CanFrame, CanId, FrameError, FrameKind, Origin, RxFrame, Timestamp};
pub use node::{DiagCounts, Diagnostic, Node, NodeStats, Tick, MAX_RUN_S, TICK};
pub use signal::{DecodeError, EncodeError, Message, MessageDef, SignalDef};

/// The DBC text this crate was generated from (for tools that hand it to cantools).
pub const DBC_TEXT: &str = include_str!("../evsil.dbc");
