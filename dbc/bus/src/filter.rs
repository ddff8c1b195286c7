//! Receive filters: which frames a receiver wants.
//!
//! SocketCAN applies them in the kernel (`CAN_RAW_FILTER`); the UDP and
//! in-process buses apply the same rule in user space. Error frames are not
//! subject to ID filters: they come only when [`OpenOptions::error_frames`]
//! asks for them.

use evsil_dbc::{CanFrame, CanId, FrameKind};

/// SocketCAN's extended-frame flag in a `can_id` word.
pub(crate) const CAN_EFF_FLAG: u32 = 0x8000_0000;
/// SocketCAN's remote-request flag.
pub(crate) const CAN_RTR_FLAG: u32 = 0x4000_0000;
/// SocketCAN's error-frame flag.
pub(crate) const CAN_ERR_FLAG: u32 = 0x2000_0000;
/// Every error class (`CAN_ERR_MASK`).
pub(crate) const CAN_ERR_MASK: u32 = 0x1FFF_FFFF;

/// Accepts frames whose ID, masked, equals this filter's ID, masked, and
/// whose ID format (standard or extended) is the filter's. Data and remote
/// frames alike.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct IdFilter {
    /// The ID to match (its format matters too).
    pub id: CanId,
    /// Which ID bits must match (`0x7FF` / `0x1FFFFFFF`: exactly this ID).
    pub mask: u32,
}

impl IdFilter {
    /// Exactly this ID.
    pub fn exact(id: CanId) -> Self {
        let mask = if id.is_extended() { 0x1FFF_FFFF } else { 0x7FF };
        Self { id, mask }
    }

    /// IDs that agree with `id` in the bits of `mask`.
    pub fn masked(id: CanId, mask: u32) -> Self {
        Self { id, mask }
    }

    fn id_mask(&self) -> u32 {
        if self.id.is_extended() {
            0x1FFF_FFFF
        } else {
            0x7FF
        }
    }

    /// True if this filter accepts the (data or remote) frame.
    pub fn matches(&self, frame: &CanFrame) -> bool {
        let m = self.mask & self.id_mask();
        frame.id().is_extended() == self.id.is_extended() && frame.id().raw() & m == self.id.raw() & m
    }

    /// The kernel's `(can_id, can_mask)` pair for this filter.
    pub(crate) fn to_kernel(self) -> (u32, u32) {
        let eff = if self.id.is_extended() { CAN_EFF_FLAG } else { 0 };
        (self.id.raw() | eff, (self.mask & self.id_mask()) | CAN_EFF_FLAG)
    }
}

/// How to open a bus.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OpenOptions {
    /// Receive only frames one of these accepts; empty: every frame.
    pub filters: Vec<IdFilter>,
    /// Deliver error frames (SocketCAN: all error classes, `CAN_RAW_ERR_FILTER`;
    /// UDP: error frames python-can peers send). Off: counted as filtered.
    pub error_frames: bool,
    /// Receive buffer to ask the kernel for, in bytes (UDP and SocketCAN). The
    /// default holds several seconds of a saturated 500 kbit/s bus, so a
    /// recorder that stalls briefly loses nothing.
    pub recv_buffer_bytes: usize,
    /// UDP: drop this bus's own datagrams, which multicast loop brings back,
    /// in the kernel (a socket filter on source address and port) instead of
    /// in user space: a node that sends a tick's frames is not woken, nor
    /// copied to, for each of them again. They are then not counted in
    /// `own_echoes`. Falls back to the user-space check (and counts) if the
    /// kernel refuses the filter. No effect on other transports.
    pub drop_own_echoes_in_kernel: bool,
}

impl Default for OpenOptions {
    fn default() -> Self {
        Self {
            filters: Vec::new(),
            error_frames: false,
            recv_buffer_bytes: 8 << 20,
            drop_own_echoes_in_kernel: false,
        }
    }
}

impl OpenOptions {
    /// True if a received frame passes the filters.
    pub fn accepts(&self, frame: &CanFrame) -> bool {
        match frame.kind() {
            FrameKind::Error => self.error_frames,
            _ => self.filters.is_empty() || self.filters.iter().any(|f| f.matches(frame)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use evsil_dbc::FrameError;

    #[test]
    fn exact_and_masked_filters() -> Result<(), FrameError> {
        let f120 = CanFrame::new(CanId::Standard(0x120), &[1])?;
        let f121 = CanFrame::new(CanId::Standard(0x121), &[1])?;
        let e120 = CanFrame::new(CanId::Extended(0x120), &[1])?;
        let exact = IdFilter::exact(CanId::Standard(0x120));
        assert!(exact.matches(&f120));
        assert!(!exact.matches(&f121));
        assert!(!exact.matches(&e120), "an extended 0x120 is another ID");
        assert!(exact.matches(&CanFrame::remote(CanId::Standard(0x120), 8)));
        let range = IdFilter::masked(CanId::Standard(0x700), 0x700);
        assert!(range.matches(&CanFrame::new(CanId::Standard(0x7FF), &[])?));
        assert!(!range.matches(&f120));
        assert_eq!(exact.to_kernel(), (0x120, 0x7FF | CAN_EFF_FLAG));
        assert_eq!(IdFilter::exact(CanId::Extended(0x1234)).to_kernel(), (0x8000_1234, 0x9FFF_FFFF));
        Ok(())
    }

    #[test]
    fn error_frames_only_when_asked() {
        let e = CanFrame::error(0x40, [0; 8]);
        let mut o = OpenOptions::default();
        assert!(!o.accepts(&e));
        o.error_frames = true;
        o.filters.push(IdFilter::exact(CanId::Standard(1)));
        assert!(o.accepts(&e), "ID filters do not apply to error frames");
    }
}
