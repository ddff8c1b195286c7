//! Service identifiers and negative response codes (ISO 14229-1 annex A).

/// A negative response code.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Nrc {
    /// 0x10: the request could not be carried out for an internal reason.
    GeneralReject = 0x10,
    /// 0x11: unknown service.
    ServiceNotSupported = 0x11,
    /// 0x12: unknown sub-function.
    SubFunctionNotSupported = 0x12,
    /// 0x13: wrong length or format.
    IncorrectMessageLengthOrInvalidFormat = 0x13,
    /// 0x21: the server is still busy with the previous request.
    BusyRepeatRequest = 0x21,
    /// 0x22: the vehicle's state does not allow it now.
    ConditionsNotCorrect = 0x22,
    /// 0x24: out of order (a key without a seed, results without a start).
    RequestSequenceError = 0x24,
    /// 0x31: an unknown identifier or a value out of range.
    RequestOutOfRange = 0x31,
    /// 0x33: needs SecurityAccess first.
    SecurityAccessDenied = 0x33,
    /// 0x35: wrong key.
    InvalidKey = 0x35,
    /// 0x36: wrong key too often: locked for the delay.
    ExceededNumberOfAttempts = 0x36,
    /// 0x37: the delay after too many wrong keys is not over.
    RequiredTimeDelayNotExpired = 0x37,
    /// 0x78: accepted, the response follows (later than P2).
    ResponsePending = 0x78,
    /// 0x7E: this sub-function is not available in the active session.
    SubFunctionNotSupportedInActiveSession = 0x7E,
    /// 0x7F: this service is not available in the active session.
    ServiceNotSupportedInActiveSession = 0x7F,
}

impl Nrc {
    /// The byte.
    pub fn code(self) -> u8 {
        self as u8
    }

    /// NRCs a server does not send for a functional (broadcast) request
    /// (ISO 14229-1 7.5: not every ECU need answer "not supported").
    pub fn suppressed_when_functional(self) -> bool {
        matches!(
            self,
            Self::ServiceNotSupported
                | Self::SubFunctionNotSupported
                | Self::RequestOutOfRange
                | Self::SubFunctionNotSupportedInActiveSession
                | Self::ServiceNotSupportedInActiveSession
        )
    }
}

/// Service identifiers of the requests the VCU serves.
pub mod sid {
    /// DiagnosticSessionControl.
    pub const SESSION_CONTROL: u8 = 0x10;
    /// ECUReset.
    pub const ECU_RESET: u8 = 0x11;
    /// ClearDiagnosticInformation.
    pub const CLEAR_DTC: u8 = 0x14;
    /// ReadDTCInformation.
    pub const READ_DTC: u8 = 0x19;
    /// ReadDataByIdentifier.
    pub const READ_DID: u8 = 0x22;
    /// SecurityAccess.
    pub const SECURITY_ACCESS: u8 = 0x27;
    /// WriteDataByIdentifier.
    pub const WRITE_DID: u8 = 0x2E;
    /// RoutineControl.
    pub const ROUTINE_CONTROL: u8 = 0x31;
    /// TesterPresent.
    pub const TESTER_PRESENT: u8 = 0x3E;
    /// The negative response's SID.
    pub const NEGATIVE: u8 = 0x7F;
    /// A positive response's SID is the request's plus this.
    pub const POSITIVE_OFFSET: u8 = 0x40;
}
