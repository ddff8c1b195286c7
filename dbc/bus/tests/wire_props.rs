//! The python-can datagram codec under arbitrary input: decoding never
//! panics, whatever the bytes; every frame survives encode then decode.

use evsil_bus::udp::wire::{decode, encode, WireError};
use evsil_dbc::{CanFrame, CanId};
use proptest::prelude::*;

fn any_frame() -> impl Strategy<Value = CanFrame> {
    let id =
        prop_oneof![(0u16..=0x7FF).prop_map(CanId::Standard), (0u32..=0x1FFF_FFFF).prop_map(CanId::Extended)];
    prop_oneof![
        6 => (id.clone(), proptest::collection::vec(any::<u8>(), 0..=8))
            .prop_map(|(id, d)| CanFrame::new(id, &d).unwrap_or(CanFrame::remote(id, 0))),
        1 => (id, 0u8..=8).prop_map(|(id, n)| CanFrame::remote(id, n)),
        1 => (0u32..=0x1FFF_FFFF, any::<[u8; 8]>()).prop_map(|(c, d)| CanFrame::error(c, d)),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(4096))]

    #[test]
    fn decode_takes_any_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        let _ = decode(&bytes);
    }

    /// Valid datagrams with a few bytes changed, cut or added: the decoder
    /// answers (usually Malformed), never panics, and anything it accepts is
    /// a well-formed classic frame.
    #[test]
    fn decode_takes_damaged_datagrams(
        frame in any_frame(),
        edits in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..6),
        cut in any::<prop::sample::Index>(),
    ) {
        let mut b = Vec::new();
        encode(&frame, 1.0, None, &mut b);
        for (at, v) in edits {
            let i = at.index(b.len());
            b[i] = v;
        }
        let n = cut.index(b.len() + 1);
        match decode(&b[..n]) {
            Ok(w) => prop_assert!(w.frame.len() <= 8),
            Err(WireError::Malformed(_)) | Err(WireError::CanFd) => {}
        }
    }

    #[test]
    fn encode_then_decode_is_identity(frame in any_frame(), ts in 0.0f64..4e9, channel in proptest::option::of("[a-z0-9]{0,40}")) {
        let mut b = Vec::new();
        encode(&frame, ts, channel.as_deref(), &mut b);
        let w = decode(&b).map_err(|e| TestCaseError::fail(e.to_string()))?;
        prop_assert_eq!(w.frame, frame);
        prop_assert_eq!(w.timestamp, Some(ts));
    }
}
