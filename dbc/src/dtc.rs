//! Diagnostic trouble codes as a tester reads them: the 3-byte DTC (SAE
//! J2012 code and failure type byte) and its ISO 14229-1 status byte.
//!
//! One home for both, because two sides use them: the VCU's DTC memory
//! (`evsil_ecu::diag::dtc`) keeps them, and the exit report
//! (`evsil_node::report`) and the run's summary print them.

/// testFailed.
pub const TF: u8 = 0x01;
/// testFailedThisOperationCycle.
pub const TFTOC: u8 = 0x02;
/// pendingDTC.
pub const PDTC: u8 = 0x04;
/// confirmedDTC.
pub const CDTC: u8 = 0x08;
/// testNotCompletedSinceLastClear.
pub const TNCSLC: u8 = 0x10;
/// testFailedSinceLastClear.
pub const TFSLC: u8 = 0x20;
/// testNotCompletedThisOperationCycle.
pub const TNCTOC: u8 = 0x40;
/// warningIndicatorRequested.
pub const WIR: u8 = 0x80;
/// The status bits that record a failure (every bit but the two
/// test-not-completed ones): a DTC with one of them set is one a tester
/// would act on.
pub const FAILURE_BITS: u8 = TF | TFTOC | PDTC | CDTC | TFSLC | WIR;

/// A 3-byte DTC: the 2-byte J2012 code (`U0110` = 0xC110: the letter in the
/// top two bits, P 00, C 01, B 10, U 11, then four digits) and the failure
/// type byte.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Dtc(pub [u8; 3]);

impl Dtc {
    /// As one number (0xC11087).
    pub fn number(self) -> u32 {
        u32::from_be_bytes([0, self.0[0], self.0[1], self.0[2]])
    }
}

impl core::fmt::Display for Dtc {
    /// `U0110-87`: the letter, the digit in bits 5-4, the low nibble, byte 1, the FTB.
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let [a, b, ftb] = self.0;
        let letter = ['P', 'C', 'B', 'U'][usize::from(a >> 6)];
        write!(f, "{letter}{:X}{:X}{b:02X}-{ftb:02X}", (a >> 4) & 0x3, a & 0x0F)
    }
}

/// One DTC of a node's memory at the end of a run, for the exit report.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DtcRecord {
    /// The DTC.
    pub dtc: Dtc,
    /// Its ISO 14229-1 status byte (the bits above).
    pub status: u8,
    /// Its occurrence counter (times testFailed went 0 -> 1, saturating).
    pub occurrences: u8,
    /// What it means ("SOC low").
    pub description: &'static str,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dtcs_print_as_j2012_codes_with_their_failure_type() {
        assert_eq!(Dtc([0x0A, 0x7D, 0x00]).to_string(), "P0A7D-00");
        assert_eq!(Dtc([0xC1, 0x10, 0x87]).to_string(), "U0110-87");
        assert_eq!(Dtc([0x5F, 0xFF, 0x01]).to_string(), "C1FFF-01");
        assert_eq!(Dtc([0xC1, 0x10, 0x87]).number(), 0xC11087);
    }
}
