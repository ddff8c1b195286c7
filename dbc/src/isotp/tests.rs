//! A tester channel and a server channel wired back to back.

use super::*;
use crate::CanFrame;
use proptest::prelude::*;
use std::time::Duration;

fn cfg(addressing: Addressing, block_size: u8, st_min: StMin, padding: Option<u8>) -> IsoTpConfig {
    IsoTpConfig { addressing, block_size, st_min, padding, ..IsoTpConfig::default() }
}

/// Sends `payload` from `a` to `b`, stepping time by `step` per round;
/// returns what `b` received, the frames on the wire and the gaps between
/// consecutive frames.
fn transfer(
    a: &mut Channel,
    b: &mut Channel,
    payload: &[u8],
    step: Duration,
) -> (Option<Vec<u8>>, Vec<CanFrame>) {
    let mut now = Duration::ZERO;
    a.send(now, payload).expect("idle sender");
    let mut wire = Vec::new();
    for _ in 0..200_000 {
        let mut a_out = Vec::new();
        if let Some(ChannelEvent::Tx(TxEvent::Error(e))) = a.poll(now, &mut a_out) {
            panic!("sender failed: {e}");
        }
        for f in &a_out {
            wire.push(*f);
            let mut b_out = Vec::new();
            let ev = b.on_frame(now, f, &mut b_out);
            for fc in &b_out {
                wire.push(*fc);
                a.on_frame(now, fc, &mut Vec::new());
            }
            if let Some(ChannelEvent::Rx(RxEvent::Message { .. })) = ev {
                return (Some(b.message().to_vec()), wire);
            }
        }
        now += step;
    }
    (None, wire)
}

fn pair(bs: u8, st: StMin, padding: Option<u8>) -> (Channel, Channel) {
    (
        Channel::new(cfg(Addressing::TESTER, 0, StMin::ZERO, padding)),
        Channel::new(cfg(Addressing::SERVER, bs, st, padding)),
    )
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn any_payload_round_trips_with_any_block_size_and_st_min(
        payload in proptest::collection::vec(any::<u8>(), 1..=MAX_MESSAGE_LEN),
        bs in any::<u8>(),
        st in prop_oneof![Just(0u8), 1u8..=3, 0xF1u8..=0xF9, Just(0x80u8)],
        padded in any::<bool>(),
    ) {
        let padding = padded.then_some(0xCC);
        let (mut tester, mut server) = pair(bs, StMin::from_raw(st), padding);
        let (got, wire) = transfer(&mut tester, &mut server, &payload, Duration::from_millis(10));
        prop_assert_eq!(got.as_deref(), Some(&payload[..]));
        // Every frame is 8 bytes when padded; sequence numbers wrap 1..15, 0..
        for f in &wire {
            prop_assert!(f.len() <= 8);
            if padded { prop_assert_eq!(f.len(), 8); }
        }
        // One flow control after the first frame and one per full block.
        let fcs = wire.iter().filter(|f| f.id() == RESPONSE_ID).count();
        let cfs = payload.len().saturating_sub(6).div_ceil(7);
        let expected = if payload.len() <= 7 { 0 } else if bs == 0 { 1 } else { 1 + (cfs - 1) / usize::from(bs) };
        prop_assert_eq!(fcs, expected);
    }

    #[test]
    fn random_frames_never_panic(frames in proptest::collection::vec(
        (prop_oneof![Just(0x7E0u16), Just(0x7DF), Just(0x7E8), 0u16..0x800], proptest::collection::vec(any::<u8>(), 0..=8), 0u64..3000),
        0..200,
    )) {
        let mut server = Channel::new(IsoTpConfig::default());
        let mut now = Duration::ZERO;
        let mut out = Vec::new();
        for (id, data, dt_us) in frames {
            now += Duration::from_micros(dt_us);
            let Some(id) = crate::CanId::standard(id) else { continue };
            let Ok(f) = CanFrame::new(id, &data) else { continue };
            if let Some(ChannelEvent::Rx(RxEvent::Message { .. })) = server.on_frame(now, &f, &mut out) {
                prop_assert!(!server.message().is_empty());
                let _ = server.send(now, &[0x7F, 0x00, 0x11]);
            }
            server.poll(now, &mut out);
            prop_assert!(out.iter().all(|f| f.id() == RESPONSE_ID));
            out.clear();
        }
    }
}

fn frame(id: crate::CanId, data: &[u8]) -> CanFrame {
    CanFrame::new(id, data).expect("8 bytes at most")
}

const T0: Duration = Duration::ZERO;

#[test]
fn a_wrong_sequence_number_abandons_the_reception() {
    let mut s = Channel::new(IsoTpConfig::default());
    let mut out = Vec::new();
    assert_eq!(s.on_frame(T0, &frame(REQUEST_ID, &[0x10, 20, 1, 2, 3, 4, 5, 6]), &mut out), None);
    assert_eq!(out.len(), 1, "flow control CTS");
    assert_eq!(out[0].data(), &[0x30, 0, 0, 0xCC, 0xCC, 0xCC, 0xCC, 0xCC]);
    let ev = s.on_frame(T0, &frame(REQUEST_ID, &[0x22, 7, 8, 9, 10, 11, 12, 13]), &mut out);
    assert_eq!(ev, Some(ChannelEvent::Rx(RxEvent::Error(RxError::WrongSn { expected: 1, got: 2 }))));
    // The rest of the message is ignored.
    assert_eq!(s.on_frame(T0, &frame(REQUEST_ID, &[0x21, 7, 8, 9, 10, 11, 12, 13]), &mut out), None);
    assert_eq!(s.counters().unexpected_cf, 1);
}

#[test]
fn a_single_frame_during_a_reception_replaces_it() {
    let mut s = Channel::new(IsoTpConfig::default());
    let mut out = Vec::new();
    s.on_frame(T0, &frame(REQUEST_ID, &[0x10, 20, 1, 2, 3, 4, 5, 6]), &mut out);
    let ev = s.on_frame(T0, &frame(REQUEST_ID, &[0x02, 0x3E, 0x00]), &mut out);
    assert_eq!(ev, Some(ChannelEvent::Rx(RxEvent::Message { functional: false, abandoned: true })));
    assert_eq!(s.message(), &[0x3E, 0x00]);
    assert_eq!(s.counters().aborted, 1);
}

#[test]
fn a_functional_single_frame_leaves_a_physical_reception_going() {
    // A tester's functional TesterPresent (3E 80 on 0x7DF, every 2 s) in the
    // middle of its own segmented request on 0x7E0: another address.
    let mut s = Channel::new(IsoTpConfig::default());
    let mut out = Vec::new();
    s.on_frame(T0, &frame(REQUEST_ID, &[0x10, 9, 0x22, 0xF1, 0x86, 0xF1, 0x8C, 0xF1]), &mut out);
    let ev = s.on_frame(T0, &frame(FUNCTIONAL_ID, &[0x02, 0x3E, 0x80, 0, 0, 0, 0, 0]), &mut out);
    assert_eq!(ev, Some(ChannelEvent::Rx(RxEvent::Message { functional: true, abandoned: false })));
    assert_eq!(s.message(), &[0x3E, 0x80]);
    let ev = s.on_frame(T0, &frame(REQUEST_ID, &[0x21, 0x86, 0xF1, 0x86, 0, 0, 0, 0]), &mut out);
    assert_eq!(ev, Some(ChannelEvent::Rx(RxEvent::Message { functional: false, abandoned: false })));
    assert_eq!(s.message(), &[0x22, 0xF1, 0x86, 0xF1, 0x8C, 0xF1, 0x86, 0xF1, 0x86]);
    assert_eq!((s.counters().messages, s.counters().aborted), (2, 0));
}

#[test]
fn a_first_frame_during_a_reception_starts_over() {
    let mut s = Channel::new(IsoTpConfig::default());
    let mut out = Vec::new();
    s.on_frame(T0, &frame(REQUEST_ID, &[0x10, 20, 1, 2, 3, 4, 5, 6]), &mut out);
    let ev = s.on_frame(T0, &frame(REQUEST_ID, &[0x10, 9, 9, 9, 9, 9, 9, 9]), &mut out);
    assert_eq!(ev, Some(ChannelEvent::Rx(RxEvent::Error(RxError::Unexpected))));
    let ev = s.on_frame(T0, &frame(REQUEST_ID, &[0x21, 8, 7, 0xCC, 0xCC, 0xCC, 0xCC, 0xCC]), &mut out);
    assert_eq!(ev, Some(ChannelEvent::Rx(RxEvent::Message { functional: false, abandoned: false })));
    assert_eq!(s.message(), &[9, 9, 9, 9, 9, 9, 8, 7, 0xCC]);
}

#[test]
fn a_message_too_long_gets_overflow() {
    let mut s = Channel::new(IsoTpConfig { max_len: 64, ..IsoTpConfig::default() });
    let mut out = Vec::new();
    let ev = s.on_frame(T0, &frame(REQUEST_ID, &[0x10, 65, 1, 2, 3, 4, 5, 6]), &mut out);
    assert_eq!(ev, Some(ChannelEvent::Rx(RxEvent::Error(RxError::Overflow(65)))));
    assert_eq!(out[0].data()[0], 0x32, "flow status overflow");
    // And the 32-bit escape, beyond 4095, always.
    let mut s = Channel::new(IsoTpConfig::default());
    out.clear();
    let ev = s.on_frame(T0, &frame(REQUEST_ID, &[0x10, 0, 0, 0, 0x10, 0, 1, 2]), &mut out);
    assert_eq!(ev, Some(ChannelEvent::Rx(RxEvent::Error(RxError::Overflow(4096)))));
    assert_eq!(out[0].data()[0], 0x32);
}

#[test]
fn a_tester_that_stops_mid_transfer_times_out_after_n_cr() {
    let mut s = Channel::new(IsoTpConfig::default());
    let mut out = Vec::new();
    s.on_frame(T0, &frame(REQUEST_ID, &[0x10, 20, 1, 2, 3, 4, 5, 6]), &mut out);
    assert_eq!(s.poll(Duration::from_millis(1000), &mut out), None);
    assert_eq!(
        s.poll(Duration::from_millis(1010), &mut out),
        Some(ChannelEvent::Rx(RxEvent::Error(RxError::TimeoutCr)))
    );
    assert!(!s.receiver.receiving());
}

#[test]
fn no_flow_control_times_out_after_n_bs_and_the_sender_is_free_again() {
    let mut s = Channel::new(IsoTpConfig::default());
    let mut out = Vec::new();
    s.send(T0, &[0x62; 20]).expect("idle");
    assert_eq!(s.send(T0, &[1]), Err(SendError::Busy));
    assert_eq!(s.poll(T0, &mut out), None);
    assert_eq!(out.len(), 1, "the first frame");
    assert_eq!(
        s.poll(Duration::from_millis(1010), &mut out),
        Some(ChannelEvent::Tx(TxEvent::Error(TxError::TimeoutBs)))
    );
    assert!(s.send(Duration::from_millis(1010), &[1]).is_ok());
}

#[test]
fn flow_control_overflow_wait_and_invalid_status() {
    let start = |s: &mut Channel| {
        s.send(T0, &[0x62; 20]).expect("idle");
        s.poll(T0, &mut Vec::new());
    };
    let mut s = Channel::new(IsoTpConfig::default());
    start(&mut s);
    let ev = s.on_frame(T0, &frame(REQUEST_ID, &[0x32, 0, 0]), &mut Vec::new());
    assert_eq!(ev, Some(ChannelEvent::Tx(TxEvent::Error(TxError::Overflow))));
    start(&mut s);
    let ev = s.on_frame(T0, &frame(REQUEST_ID, &[0x35, 0, 0]), &mut Vec::new());
    assert_eq!(ev, Some(ChannelEvent::Tx(TxEvent::Error(TxError::InvalidFs(5)))));
    start(&mut s);
    for _ in 0..8 {
        assert_eq!(s.on_frame(T0, &frame(REQUEST_ID, &[0x31, 0, 0]), &mut Vec::new()), None);
    }
    let ev = s.on_frame(T0, &frame(REQUEST_ID, &[0x31, 0, 0]), &mut Vec::new());
    assert_eq!(ev, Some(ChannelEvent::Tx(TxEvent::Error(TxError::TooManyWaits))));
    // An FC nobody waits for is ignored.
    assert_eq!(s.on_frame(T0, &frame(REQUEST_ID, &[0x30, 0, 0]), &mut Vec::new()), None);
}

#[test]
fn st_min_spaces_consecutive_frames_and_block_size_asks_again() {
    let mut s = Channel::new(IsoTpConfig::default());
    s.send(T0, &[7; 40]).expect("idle");
    let mut out = Vec::new();
    s.poll(T0, &mut out);
    // BS 2, STmin 20 ms.
    s.on_frame(T0, &frame(REQUEST_ID, &[0x30, 2, 20]), &mut out);
    let mut sent_at = Vec::new();
    let mut t = T0;
    let mut asked_again = false;
    while t < Duration::from_millis(200) {
        let before = out.len();
        s.poll(t, &mut out);
        sent_at.extend(std::iter::repeat_n(t, out.len() - before));
        if out.len() == 3 && !asked_again {
            // The block of 2 is done: the sender waits for flow control.
            assert!(s.sender.busy());
            assert_eq!(s.poll(t + Duration::from_millis(100), &mut Vec::new()), None);
            s.on_frame(t, &frame(REQUEST_ID, &[0x30, 0, 0]), &mut out);
            asked_again = true;
        }
        t += Duration::from_millis(10);
    }
    // FF, then CF1 at 0 and CF2 at 20 ms (STmin 20 ms), then after the new
    // FC (BS 0, STmin 0) the remaining 3 frames back to back at 30 ms.
    assert_eq!(out.len(), 1 + 5);
    assert_eq!(sent_at, [0, 20, 30, 30, 30].map(Duration::from_millis));
    assert!(!s.sender.busy());
}

#[test]
fn functional_requests_are_single_frames_only() {
    let mut s = Channel::new(IsoTpConfig::default());
    let mut out = Vec::new();
    assert_eq!(s.on_frame(T0, &frame(FUNCTIONAL_ID, &[0x10, 20, 1, 2, 3, 4, 5, 6]), &mut out), None);
    assert!(out.is_empty(), "no flow control for a functional first frame");
    let ev = s.on_frame(T0, &frame(FUNCTIONAL_ID, &[0x02, 0x3E, 0x80, 0, 0, 0, 0, 0]), &mut out);
    assert_eq!(ev, Some(ChannelEvent::Rx(RxEvent::Message { functional: true, abandoned: false })));
    // Frames on other IDs, remote frames: not ours.
    assert_eq!(s.on_frame(T0, &frame(RESPONSE_ID, &[0x02, 0x3E, 0x00]), &mut out), None);
    assert_eq!(s.on_frame(T0, &CanFrame::remote(REQUEST_ID, 8), &mut out), None);
}
