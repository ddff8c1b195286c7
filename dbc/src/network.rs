//! The network as a whole: which node sends what, how often, and the bus load
//! that makes at a given bit rate.

use crate::msg::MESSAGES;
use crate::signal::MessageDef;

/// Bits on the wire of a classic data frame with `len` data bytes, including
/// the worst-case number of stuff bits, the inter-frame space and all
/// overhead (Davis et al., "Controller Area Network (CAN) schedulability
/// analysis: refuted, revisited and revised", 2007):
/// standard: 47 + 8n + floor((34 + 8n - 1) / 4); extended: 67 + 8n + floor((54 + 8n - 1) / 4).
pub fn frame_bits_worst_case(len: usize, extended: bool) -> u32 {
    let n = len.min(8) as u32;
    if extended {
        67 + 8 * n + (54 + 8 * n - 1) / 4
    } else {
        47 + 8 * n + (34 + 8 * n - 1) / 4
    }
}

/// One cyclic message's share of the bus.
#[derive(Debug, Clone, Copy)]
pub struct MessageLoad {
    /// The message.
    pub def: &'static MessageDef,
    /// Worst-case bits per frame.
    pub bits: u32,
    /// Bits per second.
    pub bits_per_s: f64,
    /// Fraction of the bit rate (0..1).
    pub load: f64,
}

/// The bus load of every cyclic message of the DBC at `bitrate` bit/s.
pub fn bus_load(bitrate: u32) -> (Vec<MessageLoad>, f64) {
    let mut rows = Vec::new();
    let mut total = 0.0;
    for def in MESSAGES {
        let Some(cycle) = def.cycle_time_ms else {
            continue;
        };
        if cycle == 0 {
            continue;
        }
        let bits = frame_bits_worst_case(usize::from(def.dlc), def.id.is_extended());
        let bits_per_s = f64::from(bits) * 1000.0 / f64::from(cycle);
        let load = bits_per_s / f64::from(bitrate.max(1));
        total += load;
        rows.push(MessageLoad { def, bits, bits_per_s, load });
    }
    (rows, total)
}

/// Messages a node sends.
pub fn sent_by(node: &str) -> impl Iterator<Item = &'static MessageDef> + '_ {
    MESSAGES.iter().copied().filter(move |d| d.transmitter == node)
}

/// The message with this ID, if the DBC defines one.
pub fn message_by_id(id: crate::CanId) -> Option<&'static MessageDef> {
    MESSAGES.iter().copied().find(|d| d.id == id)
}

/// The message with this name, if the DBC defines one.
pub fn message_by_name(name: &str) -> Option<&'static MessageDef> {
    MESSAGES.iter().copied().find(|d| d.name == name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn worst_case_frame_lengths() {
        // The textbook figures: 8 bytes standard = 135 bits, 0 bytes = 55.
        assert_eq!(frame_bits_worst_case(8, false), 135);
        assert_eq!(frame_bits_worst_case(0, false), 55);
        assert_eq!(frame_bits_worst_case(8, true), 160);
    }

    #[test]
    fn design_stays_under_30_percent_at_500k() {
        let (_, total) = bus_load(500_000);
        assert!(total < 0.30, "bus load {:.1} % exceeds 30 %", total * 100.0);
    }
}
