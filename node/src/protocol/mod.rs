//! The bench protocol: the one home of everything the lockstep protocol and
//! its observers know.
//!
//! * [`Side`] (re-exported from the network): which side of the bench sent a
//!   frame, and [`Role`]: which side of the protocol a node plays;
//! * [`marker`]: the `SIL_Tick`, `SIL_TickAck` and `SIL_RecorderAck` frames,
//!   the start-up announcement, encoding and the one classifier of protocol
//!   frames;
//! * [`gate`]: when a node's tick may run, and with which frames;
//! * [`order`]: the order a lockstep log is written in;
//! * [`sent`]: a sender's order, from the stamps on its frames (both of the
//!   above put overtaken frames back with it);
//! * [`stamp`]: the virtual timestamps of a lockstep log.
//!
//! The specification for implementers of other nodes is `docs/protocol.md`.

pub mod gate;
pub mod marker;
pub mod order;
pub mod sent;
pub mod stamp;

pub use evsil_dbc::network::Side;
pub use gate::{Gate, Release};
pub use marker::{Marker, Session, HELLO, HELLO_PERIOD};

/// Which side of the protocol a node plays.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// Sends `SIL_Tick`, waits for `SIL_TickAck` (the plant).
    Master,
    /// Waits for `SIL_Tick`, answers `SIL_TickAck` (the VCU).
    Follower,
}

impl Role {
    /// The bench side that plays this role.
    pub fn side(self) -> Side {
        match self {
            Self::Master => Side::Plant,
            Self::Follower => Side::Vcu,
        }
    }

    /// The role of a bench side.
    pub fn of(side: Side) -> Self {
        match side {
            Side::Plant => Self::Master,
            Side::Vcu => Self::Follower,
        }
    }
}
