//! Replaying CAN logs (`evsil replay`, docs/replay.md).
//!
//! * **Bus playback** ([`playback`]): a log's frames back on a bus at their
//!   recorded relative times, on absolute CLOCK_MONOTONIC deadlines.
//! * **Regression replay** ([`engine`]): the VCU or the plant library driven,
//!   open loop and as fast as it runs, by the frames the *other* side sent in
//!   a log; its frames compared signal by signal with the log's
//!   ([`compare`], with [`tolerance`]s), the first divergence named.
//!
//! The pieces are pure where they can be: [`source`] reads and counts,
//! [`cut`] turns log frames into the node's ticks (the rule is documented
//! there), [`compare`] judges a tick, [`summary`] and [`plot`] present the
//! outcome; only [`playback::play`] touches a clock and a socket.

pub mod authenticity;
pub mod compare;
pub mod cut;
pub mod engine;
pub mod nodes;
pub mod playback;
pub mod plot;
pub mod source;
pub mod summary;
pub mod tolerance;
