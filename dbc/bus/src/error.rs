//! Why a bus could not be opened or used.

use std::io;

/// Errors of the transports. Malformed input from the bus is never one of
/// these: it is counted in [`crate::BusStats`] and skipped.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// The URL does not name a bus.
    #[error("bad bus URL {url:?}: {reason}")]
    BadUrl {
        /// The URL as given.
        url: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The URL's scheme names no transport (a command that accepts fewer
    /// or other buses can say its own list instead).
    #[error(
        "bad bus URL {url:?}: unknown bus; use socketcan:IFACE, udp, udp:GROUP:PORT, \
         udp:GROUP:PORT@IFACE_ADDR (each also as udp+batch...), mem:NAME or auto"
    )]
    UnknownScheme {
        /// The URL as given.
        url: String,
    },
    /// `socket(AF_CAN)` was refused: the kernel was built without CAN.
    #[error(
        "this kernel has no CAN support (AF_CAN refused): use --bus udp, or run inside scripts/vm-test.sh"
    )]
    NoCanSupport,
    /// The named SocketCAN interface does not exist.
    #[error("{iface} does not exist: create it with scripts/vcan-up.sh {iface}, or use --bus udp")]
    NoSuchInterface {
        /// Interface name.
        iface: String,
    },
    /// The interface exists but is not a CAN interface, or is down.
    #[error("{iface} cannot be used for CAN: {reason}")]
    NotCan {
        /// Interface name.
        iface: String,
        /// What the kernel said.
        reason: String,
    },
    /// Opening or configuring a socket failed.
    #[error("{bus}: {what}: {source}")]
    Io {
        /// The bus (its URL).
        bus: String,
        /// What was being done.
        what: &'static str,
        /// The OS error.
        #[source]
        source: io::Error,
    },
    /// The socket's send buffer is full: the frame was dropped, not queued.
    #[error(
        "{bus}: send buffer full, frame dropped (the receivers or the CAN controller are not keeping up)"
    )]
    TxBufferFull {
        /// The bus (its URL).
        bus: String,
    },
    /// The bus cannot carry this frame.
    #[error("{bus}: cannot send {frame}: {reason}")]
    Unsupported {
        /// The bus (its URL).
        bus: String,
        /// The frame, in candump form.
        frame: String,
        /// Why not.
        reason: &'static str,
    },
    /// `Bus::open` was called outside a tokio runtime.
    #[error(
        "{bus}: opening a bus needs a tokio runtime (call Bus::open inside Runtime::block_on or enter())"
    )]
    NoRuntime {
        /// The bus (its URL).
        bus: String,
    },
    /// Every sender of an in-process bus is gone.
    #[error("{bus}: the bus is closed")]
    Closed {
        /// The bus (its URL).
        bus: String,
    },
}

impl BusError {
    pub(crate) fn io(bus: &str, what: &'static str, source: io::Error) -> Self {
        Self::Io { bus: bus.to_string(), what, source }
    }
}
