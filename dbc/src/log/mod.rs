//! CAN log formats.
//!
//! * [`candump`]: the can-utils log format (`candump -l`, `candump -L`,
//!   `canplayer`, python-can's `.log` files), one frame per line:
//!   `(1436509052.249713) vcan0 044#2A366C2BBA`.

pub mod candump;

pub use candump::{LogError, LogRecord, Reader, Writer};
