//! ISO-TP (ISO 15765-2): diagnostic messages of up to 4095 bytes over
//! classic CAN, as a pure library (time passed in, no I/O, no clock reads).
//!
//! * [`frame`]: the protocol control information (PCI) codec: single,
//!   first, consecutive and flow-control frames as a [`frame::Repr`]
//!   (smoltcp style: `parse` from bytes, `emit` into a frame);
//! * [`config`]: addressing, block size, STmin, padding and the N_As, N_Bs,
//!   N_Cr timeouts;
//! * [`sender`]: segmentation, flow control, STmin and block size of the
//!   peer;
//! * [`receiver`]: reassembly, flow control we send, sequence numbers,
//!   overflow and N_Cr.
//!
//! 11-bit normal addressing only: one CAN ID per direction, the whole
//! 8-byte payload is PCI + data. The bench's diagnostic IDs are the OBD
//! convention for the first ECU ([`REQUEST_ID`], [`RESPONSE_ID`],
//! [`FUNCTIONAL_ID`]); they live here, not in `evsil.dbc`, because ISO-TP
//! frames are no DBC messages (they have no fixed signal layout). They could
//! be declared in the DBC later as messages without signals.
//!
//! A node drives both halves once per tick: [`receiver::Receiver::on_frame`]
//! for every received frame with its ID, [`receiver::Receiver::poll`] and
//! [`sender::Sender::poll`] for timeouts and the frames due now.

pub mod channel;
pub mod config;
pub mod frame;
pub mod receiver;
pub mod sender;

pub use channel::{Channel, ChannelEvent};
pub use config::{Addressing, IsoTpConfig, StMin, Timing};
pub use frame::{FlowStatus, ParseError, Repr, MAX_MESSAGE_LEN};
pub use receiver::{Receiver, RxCounters, RxError, RxEvent};
pub use sender::{SendError, Sender, TxError, TxEvent};

use crate::CanId;

/// Physical request ID of the VCU (tester -> VCU), 0x7E0.
pub const REQUEST_ID: CanId = CanId::standard_const(0x7E0);
/// Response ID of the VCU (VCU -> tester), 0x7E8.
pub const RESPONSE_ID: CanId = CanId::standard_const(0x7E8);
/// Functional (broadcast) request ID, 0x7DF: every ECU listens, single frames only.
pub const FUNCTIONAL_ID: CanId = CanId::standard_const(0x7DF);

/// True for the IDs a tester sends to the VCU on (physical or functional).
pub fn is_request_id(id: CanId) -> bool {
    id == REQUEST_ID || id == FUNCTIONAL_ID
}

/// True for any of the diagnostic IDs (requests and the response).
pub fn is_diagnostic_id(id: CanId) -> bool {
    is_request_id(id) || id == RESPONSE_ID
}

#[cfg(test)]
mod tests;
