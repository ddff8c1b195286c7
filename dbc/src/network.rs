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

/// The two sides of the bench. The plant plays the DBC nodes MCU, BMS and
/// ESC; the VCU (the software under test) plays VCU. Everything else on the
/// bus (testers, the recorder's `SIL_RecorderAck`, unknown IDs) is no side's.
///
/// This is the one place that maps DBC transmitters to sides: the cores use
/// it to recognise their own frames, the shells to gate and filter, the
/// recorder and the analysis to attribute frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Side {
    /// The plant (DBC transmitters MCU, BMS, ESC).
    Plant,
    /// The VCU (DBC transmitter VCU).
    Vcu,
}

impl Side {
    /// Both sides, plant first.
    pub const ALL: [Side; 2] = [Side::Plant, Side::Vcu];

    /// The DBC nodes this side transmits as.
    pub fn transmitters(self) -> &'static [&'static str] {
        match self {
            Self::Plant => &["MCU", "BMS", "ESC"],
            Self::Vcu => &["VCU"],
        }
    }

    /// "plant" or "vcu".
    pub fn name(self) -> &'static str {
        match self {
            Self::Plant => "plant",
            Self::Vcu => "vcu",
        }
    }

    /// The side called `name` ("plant", "vcu").
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.name() == name)
    }

    /// The other side.
    pub fn peer(self) -> Self {
        match self {
            Self::Plant => Self::Vcu,
            Self::Vcu => Self::Plant,
        }
    }

    /// The side a DBC transmitter belongs to.
    pub fn of_transmitter(node: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.transmitters().contains(&node))
    }

    /// The side that sends the message `def`.
    pub fn of_message(def: &MessageDef) -> Option<Self> {
        Self::of_transmitter(def.transmitter)
    }

    /// The side that sends frames with this ID, if the DBC names one.
    pub fn of_id(id: crate::CanId) -> Option<Self> {
        message_by_id(id).and_then(Self::of_message)
    }

    /// The messages this side sends.
    pub fn messages(self) -> impl Iterator<Item = &'static MessageDef> {
        MESSAGES.iter().copied().filter(move |d| Self::of_message(d) == Some(self))
    }
}

impl std::fmt::Display for Side {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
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
    fn every_message_has_a_side_but_the_recorders() {
        for d in MESSAGES {
            let side = Side::of_message(d);
            assert_eq!(side.is_none(), d.transmitter == "TESTER", "{} sent by {}", d.name, d.transmitter);
        }
        assert_eq!(Side::of_id(crate::msg::defs::VCU_MOTOR_CMD.id), Some(Side::Vcu));
        assert_eq!(Side::of_id(crate::msg::defs::SIL_TICK.id), Some(Side::Plant));
        assert_eq!(Side::from_name("vcu").map(Side::peer), Some(Side::Plant));
    }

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
