//! A tester (an ISO-TP channel on the tester's IDs) against the server and
//! a real VCU, ticking every 10 ms.

use super::dtc::{self, Dtc, Observation, CDTC, PDTC, TF, TFSLC, TFTOC, TNCSLC, TNCTOC};
use super::security::key_for;
use super::*;
use crate::config::{DriverConfig, VcuConfig};
use crate::cycle::DriveCycle;
use crate::monitor::LinkStatus;
use crate::vcu::{BmsValues, EscValues, McuValues};
use evsil_dbc::isotp::{Addressing, IsoTpConfig, FUNCTIONAL_ID, REQUEST_ID};
use evsil_dbc::msg::val::{BmsState, McuState};
use evsil_dbc::{CanId, Timestamp, TICK};
use proptest::prelude::*;

struct Bench {
    server: DiagServer,
    vcu: Vcu,
    tester: Channel,
    now: Duration,
    speed: f64,
    mcu_silent: bool,
}

fn inputs(speed: f64, mcu_silent: bool) -> VcuInputs {
    let mut i = VcuInputs::healthy(
        McuValues {
            state: McuState::Run,
            speed_rpm: speed * 92.7,
            max_drive_nm: 294.0,
            max_regen_nm: 294.0,
            ..Default::default()
        },
        BmsValues {
            state: BmsState::Normal,
            discharge_limit_kw: 200.0,
            charge_limit_kw: 100.0,
            soc_pct: 80.0,
            ..Default::default()
        },
        EscValues { vehicle_speed_kmh: speed, hyd_brake_torque_nm: 0.0 },
    );
    if mcu_silent {
        i.mcu_link = LinkStatus { timed_out: true, ..LinkStatus::SILENT };
    }
    i
}

impl Bench {
    fn new() -> Self {
        let cycle = DriveCycle::step(30.0, 600.0).expect("a step cycle");
        let vcu =
            Vcu::new(cycle, &DriverConfig::default(), &VcuConfig::default()).expect("default calibration");
        let tester = Channel::new(IsoTpConfig { addressing: Addressing::TESTER, ..IsoTpConfig::default() });
        Self {
            server: DiagServer::default(),
            vcu,
            tester,
            now: Duration::ZERO,
            speed: 0.0,
            mcu_silent: false,
        }
    }

    /// One VCU tick with `rx`; returns the server's frames.
    fn tick(&mut self, rx: &[CanFrame]) -> Vec<CanFrame> {
        let inp = inputs(self.speed, self.mcu_silent);
        let out = self.vcu.step(self.now, TICK, &inp);
        let rx: Vec<RxFrame> = rx.iter().map(|f| RxFrame::new(Timestamp(0), *f)).collect();
        let mut tx = Vec::new();
        self.server.tick(self.now, &rx, &mut self.vcu, &inp, &out, &mut tx);
        self.now += TICK;
        tx
    }

    fn run(&mut self, ticks: usize) {
        for _ in 0..ticks {
            self.tick(&[]);
        }
    }

    /// Sends `req` (physically or functionally), returns the responses
    /// received within `ticks` ticks.
    fn exchange(&mut self, req: &[u8], functional: bool, ticks: usize) -> Vec<Vec<u8>> {
        let mut to_server = Vec::new();
        if functional {
            let mut data = [0xCC; 8];
            data[0] = req.len() as u8;
            data[1..=req.len()].copy_from_slice(req);
            to_server.push(CanFrame::new(FUNCTIONAL_ID, &data).expect("8 bytes"));
        } else {
            self.tester.send(self.now, req).expect("tester idle");
        }
        let mut got = Vec::new();
        for _ in 0..ticks {
            self.tester.poll(self.now, &mut to_server);
            let frames = std::mem::take(&mut to_server);
            for f in self.tick(&frames) {
                if let Some(ChannelEvent::Rx(RxEvent::Message { .. })) =
                    self.tester.on_frame(self.now, &f, &mut to_server)
                {
                    got.push(self.tester.message().to_vec());
                }
            }
        }
        got
    }

    /// The one response to `req` (the final one after any 0x78).
    fn request(&mut self, req: &[u8]) -> Vec<u8> {
        let mut r = self.exchange(req, false, 30);
        r.retain(|m| m.as_slice() != [0x7F, req[0], 0x78]);
        assert_eq!(r.len(), 1, "one response to {req:02X?}: {r:02X?}");
        r.remove(0)
    }

    /// One tick with these frames from the tester (built by hand, so a tick
    /// may carry several requests); returns the messages the tester
    /// received from the server's frames of that tick.
    fn tick_with(&mut self, frames: &[CanFrame]) -> Vec<Vec<u8>> {
        let mut got = Vec::new();
        let mut fc = Vec::new();
        for f in self.tick(frames) {
            if let Some(ChannelEvent::Rx(RxEvent::Message { .. })) =
                self.tester.on_frame(self.now, &f, &mut fc)
            {
                got.push(self.tester.message().to_vec());
            }
        }
        got
    }

    fn unlock(&mut self) {
        assert_eq!(self.request(&[0x10, 0x03])[..2], [0x50, 0x03]);
        let seed = self.request(&[0x27, 0x01]);
        let seed = u32::from_be_bytes(seed[2..6].try_into().expect("4-byte seed"));
        let key = key_for(seed).to_be_bytes();
        assert_eq!(self.request(&[0x27, 0x02, key[0], key[1], key[2], key[3]]), [0x67, 0x02]);
    }
}

fn nrc(sid: u8, code: u8) -> Vec<u8> {
    vec![0x7F, sid, code]
}

/// A single frame of `req` on `id` (0x7E0 physical, 0x7DF functional), padded.
fn single(id: CanId, req: &[u8]) -> CanFrame {
    let mut data = [0xCC; 8];
    data[0] = req.len() as u8;
    data[1..=req.len()].copy_from_slice(req);
    CanFrame::new(id, &data).expect("8 bytes")
}

#[test]
fn session_control_reports_p2_and_p2_star() {
    let mut b = Bench::new();
    assert_eq!(b.request(&[0x10, 0x03]), [0x50, 0x03, 0x00, 0x32, 0x01, 0xF4]);
    assert_eq!(b.server.uds().session(), server::Session::Extended);
    assert_eq!(b.request(&[0x22, 0xF1, 0x86]), [0x62, 0xF1, 0x86, 0x03]);
    // S3: without requests the session falls back after 5 s; TesterPresent
    // (functional, suppressed) keeps it.
    for _ in 0..8 {
        assert!(b.exchange(&[0x3E, 0x80], true, 100).is_empty(), "suppressed positive response");
    }
    assert_eq!(b.server.uds().session(), server::Session::Extended);
    b.run(510);
    assert_eq!(b.server.uds().session(), server::Session::Default);
    assert_eq!(b.request(&[0x10, 0x02]), nrc(0x10, 0x12));
    assert_eq!(b.request(&[0x10, 0x01, 0x00]), nrc(0x10, 0x13));
    assert_eq!(b.request(&[0x3E, 0x00]), [0x7E, 0x00]);
}

#[test]
fn identification_and_live_values() {
    let mut b = Bench::new();
    let vin = b.request(&[0x22, 0xF1, 0x90]);
    assert_eq!(&vin[..3], &[0x62, 0xF1, 0x90]);
    assert_eq!(&vin[3..], did::VIN, "a 20-byte response: first and consecutive frames");
    let sw = b.request(&[0x22, 0xF1, 0x95]);
    assert!(sw[3..].starts_with(b"evsil-ecu "), "{sw:02X?}");
    b.speed = 12.34;
    b.run(200); // INIT -> READY -> DRIVE
    let r = b.request(&[0x22, 0x01, 0x00, 0x01, 0x01, 0x01, 0x02, 0x12, 0x34]);
    // Unknown 0x1234 left out.
    assert_eq!(r, [0x62, 0x01, 0x00, 0x04, 0xD2, 0x01, 0x01, 0x1F, 0x40, 0x01, 0x02, 0x02]);
    assert_eq!(b.request(&[0x22, 0x12, 0x34]), nrc(0x22, 0x31));
    assert_eq!(b.request(&[0x22, 0xF1]), nrc(0x22, 0x13));
    assert_eq!(b.request(&[0x99]), nrc(0x99, 0x11));
    // Functional requests: "not supported" answers are suppressed.
    assert!(b.exchange(&[0x99], true, 5).is_empty());
    assert_eq!(b.exchange(&[0x22, 0x01, 0x02], true, 5), [vec![0x62, 0x01, 0x02, 0x02]]);
    // The exit report's counts: 8 requests, 7 answered, 3 of them negative
    // (the suppressed functional 0x99 is served, not answered).
    let c = b.server.counts();
    assert_eq!((c.requests, c.responses, c.negative_responses, c.transport_errors), (8, 7, 3, 0), "{c:?}");
}

#[test]
fn security_access_and_a_calibration_write_change_the_driver() {
    let mut b = Bench::new();
    assert_eq!(b.request(&[0x2E, 0x03, 0x00, 0x00, 0x00]), nrc(0x2E, 0x7F), "default session");
    assert_eq!(b.request(&[0x27, 0x01]), nrc(0x27, 0x7F), "default session: not the service's");
    b.request(&[0x10, 0x03]);
    assert_eq!(b.request(&[0x2E, 0x03, 0x00, 0x00, 0x00]), nrc(0x2E, 0x33), "locked");
    assert_eq!(b.request(&[0x27, 0x02, 0, 0, 0, 0]), nrc(0x27, 0x24), "key without seed");
    assert_eq!(b.request(&[0x27, 0x05]), nrc(0x27, 0x12));
    for code in [0x35, 0x35, 0x36] {
        let seed = b.request(&[0x27, 0x01]);
        let wrong = (u32::from_be_bytes(seed[2..6].try_into().expect("seed")) ^ 0xFFFF).to_be_bytes();
        assert_eq!(b.request(&[0x27, 0x02, wrong[0], wrong[1], wrong[2], wrong[3]]), nrc(0x27, code));
    }
    assert_eq!(b.request(&[0x27, 0x01]), nrc(0x27, 0x37), "the delay");
    // TesterPresent through the 10 s delay keeps the session.
    for _ in 0..11 {
        b.exchange(&[0x3E, 0x80], true, 100);
    }
    b.unlock();
    assert_eq!(b.request(&[0x27, 0x01]), [0x67, 0x01, 0, 0, 0, 0], "already unlocked: seed 0");
    // Kp = 0 (raw 0), Ki stays 0: the driver stops pressing the throttle.
    b.speed = 10.0;
    b.run(200);
    let pedals = b.request(&[0x22, 0x01, 0x04]);
    assert_eq!(&pedals[3..5], &[0x27, 0x10], "throttle 100 % at 20 km/h below target");
    let seen = b.exchange(&[0x2E, 0x03, 0x00, 0x00, 0x00], false, 30);
    assert_eq!(seen, [nrc(0x2E, 0x78), vec![0x6E, 0x03, 0x00]], "pending, then the response");
    assert_eq!(b.vcu.driver_gains(), (0.0, 0.0));
    let pedals = b.request(&[0x22, 0x01, 0x04]);
    assert_eq!(&pedals[3..5], &[0, 0], "no throttle with Kp = 0");
    assert_eq!(b.request(&[0x2E, 0x03, 0x02, 0x00, 0x00]), nrc(0x2E, 0x31), "speed limit 0");
    assert_eq!(b.request(&[0x2E, 0x03, 0x02, 0x01]), nrc(0x2E, 0x13));
    assert_eq!(b.request(&[0x2E, 0xF1, 0x90, 0x00]), nrc(0x2E, 0x31), "the VIN is not writable");
    // Gains past the plausible (a 2-byte typo: Kp 655.35, Ki 65.535) are refused, the old ones kept.
    assert_eq!(b.request(&[0x2E, 0x03, 0x00, 0xFF, 0xFF]), nrc(0x2E, 0x31), "Kp 655.35");
    assert_eq!(b.request(&[0x2E, 0x03, 0x01, 0x4E, 0x21]), nrc(0x2E, 0x31), "Ki 20.001");
    assert_eq!(b.vcu.driver_gains(), (0.0, 0.0));
    assert_eq!(
        b.exchange(&[0x2E, 0x03, 0x00, 0x27, 0x10], false, 30)[1],
        [0x6E, 0x03, 0x00],
        "Kp 100: the most"
    );
    assert_eq!(b.vcu.driver_gains(), (100.0, 0.0));
    assert_eq!(b.request(&[0x2E, 0x03, 0x02, 0x01, 0xF4]), [0x6E, 0x03, 0x02]);
    assert_eq!(b.vcu.calibration().speed_limit_kmh, 50.0);
    assert_eq!(b.request(&[0x22, 0x03, 0x02]), [0x62, 0x03, 0x02, 0x01, 0xF4]);
    let c = b.server.counts();
    assert_eq!((c.calibration_writes, c.ecu_resets), (3, 0), "Kp 0, Kp 100, the limit; refusals not counted");
    // A session change locks again.
    b.request(&[0x10, 0x03]);
    assert_eq!(b.request(&[0x2E, 0x03, 0x00, 0x01, 0xF4]), nrc(0x2E, 0x33));
}

const U0110_87: Dtc = Dtc([0xC1, 0x10, 0x87]);

#[test]
fn a_lost_mcu_sets_u0110_with_snapshot_and_the_status_follows_cycles() {
    let mut b = Bench::new();
    b.speed = 25.0;
    b.run(200);
    assert_eq!(b.request(&[0x19, 0x02, 0x09]), [0x59, 0x02, 0xFF], "no DTC failed or confirmed");
    assert_eq!(b.server.dtcs().recorded().count(), 0, "the exit report lists none");
    b.mcu_silent = true;
    b.run(3);
    let status = TF | TFTOC | PDTC | CDTC | TFSLC | dtc::WIR;
    // The exit report lists what a tester reads, with the same status byte.
    let listed: Vec<_> = b.server.dtcs().recorded().map(|d| (d.dtc, d.status, d.occurrences)).collect();
    assert_eq!(listed, [(U0110_87, status, 1)]);
    assert_eq!(b.request(&[0x19, 0x02, 0x01]), [0x59, 0x02, 0xFF, 0xC1, 0x10, 0x87, status]);
    assert_eq!(b.request(&[0x19, 0x01, 0x08]), [0x59, 0x01, 0xFF, 0x01, 0x00, 0x01]);
    // Snapshot at first detection: 25 km/h, SOC 80 %, state, torque.
    let snap = b.request(&[0x19, 0x04, 0xC1, 0x10, 0x87, 0x01]);
    assert_eq!(&snap[..11], &[0x59, 0x04, 0xC1, 0x10, 0x87, status, 0x01, 4, 0x01, 0x00, 0x09]);
    assert_eq!(&snap[11..14], &[0xC4, 0x01, 0x01], "25.00 km/h, then DID 0x0101");
    assert_eq!(&snap[14..18], &[0x1F, 0x40, 0x01, 0x02], "80 %, then DID 0x0102");
    // The tick's values: the VCU reacted in the tick it detected the loss.
    assert_eq!(snap[18], 4, "SAFE, entered in the tick of the first detection");
    b.mcu_silent = false;
    b.run(20);
    b.mcu_silent = true;
    b.run(2);
    b.mcu_silent = false;
    b.run(20);
    assert_eq!(
        b.request(&[0x19, 0x06, 0xC1, 0x10, 0x87, 0x01]),
        [0x59, 0x06, 0xC1, 0x10, 0x87, status & !TF & !dtc::WIR, 0x01, 2]
    );
    assert_eq!(b.request(&[0x19, 0x06, 0xC1, 0x10, 0x87, 0x07]), nrc(0x19, 0x31));
    assert_eq!(b.request(&[0x19, 0x04, 0x12, 0x34, 0x56, 0x01]), nrc(0x19, 0x31));
    assert_eq!(b.request(&[0x19, 0x42, 0x01]), nrc(0x19, 0x12));
    assert_eq!(b.request(&[0x19, 0x02]), nrc(0x19, 0x13));
    // ECUReset while moving: refused; stopped: a new operation cycle.
    assert_eq!(b.request(&[0x11, 0x01]), nrc(0x11, 0x22));
    b.speed = 0.0;
    assert_eq!(b.exchange(&[0x11, 0x01], false, 1), [vec![0x51, 0x01]], "answered in the tick");
    assert_eq!(b.vcu.state(), crate::state::VcuState::Init, "the VCU restarted");
    assert_eq!(b.server.dtcs().status(U0110_87), Some(PDTC | CDTC | TFSLC | TNCTOC));
    b.run(5);
    // Tested and passed in a whole cycle: no longer pending, still confirmed
    // (and tested again, passed, in the new cycle's ticks since).
    b.request(&[0x11, 0x01]);
    assert_eq!(b.server.dtcs().status(U0110_87), Some(CDTC | TFSLC));
    // Supported DTCs: all 17.
    assert_eq!(b.request(&[0x19, 0x0A]).len(), 3 + 4 * dtc::COUNT);
    // Clear (0x78 first, NVM), all DTCs back to 0x50.
    assert_eq!(b.exchange(&[0x14, 0xFF, 0xFF, 0xFF], false, 30), [nrc(0x14, 0x78), vec![0x54]]);
    assert_eq!(b.server.dtcs().recorded().count(), 0, "cleared: the exit report lists none");
    // Cleared (0x50), then tested and passed in the ticks since: 0.
    assert_eq!(b.server.dtcs().status(U0110_87), Some(0));
    assert_eq!(b.server.dtcs().occurrences(U0110_87), Some(0));
    assert_eq!(
        b.request(&[0x19, 0x04, 0xC1, 0x10, 0x87, 0xFF]),
        [0x59, 0x04, 0xC1, 0x10, 0x87, 0x00],
        "no snapshot"
    );
    assert_eq!(b.request(&[0x14, 0x12, 0x34, 0x56]), nrc(0x14, 0x31));
}

#[test]
fn the_leave_safe_routine_needs_security_and_no_fault() {
    let mut b = Bench::new();
    b.speed = 25.0;
    b.run(200);
    assert_eq!(b.request(&[0x31, 0x01, 0x02, 0x01]), nrc(0x31, 0x7F));
    b.unlock();
    assert_eq!(b.request(&[0x31, 0x03, 0x02, 0x01]), nrc(0x31, 0x24), "results before a start");
    assert_eq!(b.request(&[0x31, 0x01, 0x02, 0x01]), nrc(0x31, 0x22), "not in SAFE");
    b.mcu_silent = true;
    b.run(2);
    assert_eq!(b.request(&[0x31, 0x01, 0x02, 0x01]), nrc(0x31, 0x22), "the fault is present");
    b.mcu_silent = false;
    b.run(1);
    assert_eq!(b.vcu.state(), crate::state::VcuState::Safe);
    assert_eq!(b.request(&[0x31, 0x01, 0x02, 0x01]), [0x71, 0x01, 0x02, 0x01, 0x00]);
    assert_eq!(b.vcu.state(), crate::state::VcuState::Degraded);
    assert_eq!(b.request(&[0x31, 0x03, 0x02, 0x01]), [0x71, 0x03, 0x02, 0x01, 0x00]);
    assert_eq!(b.request(&[0x31, 0x02, 0x02, 0x01]), nrc(0x31, 0x12));
    assert_eq!(b.request(&[0x31, 0x01, 0xAB, 0xCD]), nrc(0x31, 0x31));
}

#[test]
fn a_request_during_a_pending_one_is_busy() {
    let mut b = Bench::new();
    b.unlock();
    b.tester.send(b.now, &[0x2E, 0x03, 0x00, 0x01, 0xF4]).expect("idle");
    let mut f = Vec::new();
    b.tester.poll(b.now, &mut f);
    b.tick(&f);
    let r = b.exchange(&[0x22, 0xF1, 0x90], false, 30);
    assert_eq!(r, [nrc(0x22, 0x21), vec![0x6E, 0x03, 0x00]], "busy, then the pending write's response");
    // The 0x78 before the write's answer is neither a response nor a refusal.
    let c = b.server.counts();
    assert_eq!((c.requests, c.responses, c.negative_responses), (5, 5, 1), "{c:?}");
}

#[test]
fn dtc_status_bits_through_clear_and_cycles() {
    let mut m = DtcMemory::default();
    m.new_operation_cycle();
    assert!(m.iter().all(|d| d.status == TNCSLC | TNCTOC));
    let live = LiveValues { state: crate::state::VcuState::Drive, ..LiveValues::default() };
    let healthy = Observation { links: [LinkStatus::OK; 3], seen: [true; 3], live, ..Observation::default() };
    m.update(&healthy);
    assert_eq!(m.status(U0110_87), Some(0));
    // The reserved SecOC DTCs have no test on these messages: never "passed".
    let secoc = Dtc([0xC1, 0x10, 0x81]);
    assert_eq!(m.status(secoc), Some(TNCSLC | TNCTOC), "{secoc}");
    // 40 cycles without failure age a confirmed DTC out.
    let mut lost = healthy;
    lost.links[0] = LinkStatus { timed_out: true, ..LinkStatus::SILENT };
    m.update(&lost);
    for _ in 0..dtc::AGING_CYCLES {
        m.new_operation_cycle();
        m.update(&healthy);
        assert_ne!(m.status(U0110_87).map(|s| s & TFSLC), Some(0));
    }
    // The 40th passed cycle ends here.
    m.new_operation_cycle();
    assert_eq!(m.status(U0110_87), Some(TFSLC | TNCTOC));
    assert_eq!(m.occurrences(U0110_87), Some(1));
    assert_eq!(U0110_87.to_string(), "U0110-87");
    assert_eq!(Dtc([0x0A, 0x7D, 0x00]).to_string(), "P0A7D-00");
}

fn frame_strategy() -> impl Strategy<Value = CanFrame> {
    (prop_oneof![Just(0x7E0u16), Just(0x7DF)], proptest::collection::vec(any::<u8>(), 0..=8), any::<bool>())
        .prop_map(|(id, data, structured)| {
            let mut data = data;
            if structured && !data.is_empty() {
                // Mostly plausible PCIs: single frames of real services, first frames, CFs.
                data[0] = [0x02, 0x03, 0x06, 0x10, 0x21, 0x30][usize::from(data[0]) % 6];
                if data.len() > 1 {
                    data[1] = [0x10, 0x11, 0x14, 0x19, 0x22, 0x27, 0x2E, 0x31, 0x3E, 0x00]
                        [usize::from(data[1]) % 10];
                }
            }
            CanFrame::new(CanId::standard_const(id), &data).expect("8 bytes at most")
        })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn random_frames_into_the_server_never_panic_and_only_0x7e8_comes_out(
        ticks in proptest::collection::vec(proptest::collection::vec(frame_strategy(), 0..4), 1..120),
    ) {
        let mut b = Bench::new();
        b.speed = 1.0;
        for rx in ticks {
            for f in b.tick(&rx) {
                prop_assert_eq!(f.id(), evsil_dbc::isotp::RESPONSE_ID);
            }
        }
    }

    #[test]
    fn random_requests_never_panic(req in proptest::collection::vec(any::<u8>(), 1..64), functional in any::<bool>()) {
        let mut b = Bench::new();
        b.unlock();
        let mut uds = server::Uds::default();
        let mut resp = Vec::new();
        let mut dtcs = DtcMemory::default();
        let mut target = VcuTarget { vcu: &mut b.vcu, detected: FaultSet::EMPTY };
        let live = LiveValues::default();
        if uds.handle(Duration::ZERO, &req, functional, &live, &mut dtcs, &mut target, &mut resp) == Reply::Send {
            prop_assert!(!resp.is_empty());
            prop_assert!(resp[0] == 0x7F || resp[0] == req[0].wrapping_add(0x40));
        }
    }
}

#[test]
fn the_nrc_order_is_iso_14229s_session_before_length_and_sub_function() {
    let mut b = Bench::new();
    // Default session: the service is not available here (0x7F), whatever
    // the request's length or sub-function.
    for req in
        [&[0x27][..], &[0x27, 0x01], &[0x27, 0x05], &[0x2E, 0x03, 0x00], &[0x2E], &[0x31, 0x01], &[0x31]]
    {
        assert_eq!(b.request(req), nrc(req[0], 0x7F), "{req:02X?}");
    }
    assert!(b.exchange(&[0x27, 0x01], true, 3).is_empty(), "0x7F is not sent to a functional request");
    b.request(&[0x10, 0x03]);
    // Extended: minimum length (0x13), then the sub-function (0x12), then the
    // service's own checks (length, identifier 0x31, security 0x33).
    assert_eq!(b.request(&[0x27]), nrc(0x27, 0x13));
    assert_eq!(b.request(&[0x27, 0x05]), nrc(0x27, 0x12));
    assert_eq!(b.request(&[0x27, 0x01, 0x00]), nrc(0x27, 0x13));
    assert_eq!(b.request(&[0x2E, 0x03, 0x00]), nrc(0x2E, 0x13));
    assert_eq!(b.request(&[0x31]), nrc(0x31, 0x13));
    assert_eq!(b.request(&[0x31, 0x01]), nrc(0x31, 0x13));
    assert_eq!(b.request(&[0x31, 0x02, 0x12, 0x34]), nrc(0x31, 0x12), "sub-function before identifier");
    assert_eq!(b.request(&[0x31, 0x02]), nrc(0x31, 0x12), "sub-function before length");
    assert_eq!(b.request(&[0x31, 0x01, 0x12, 0x34]), nrc(0x31, 0x31));
    assert_eq!(b.request(&[0x31, 0x01, 0x02, 0x01]), nrc(0x31, 0x33), "locked");
    assert_eq!(b.request(&[0x31, 0x01, 0x02, 0x01, 0x00]), nrc(0x31, 0x13));
}

#[test]
fn a_suppressed_tester_present_during_a_pending_write_is_served_silently() {
    let mut b = Bench::new();
    b.unlock();
    // udsoncan writes a DID while a keep-alive thread sends `3E 80` on 0x7DF
    // every 50 ms: the client must see 0x78, then the write's answer, and
    // nothing else (a `7F 3E 21` broke it: "Expected=0x6e").
    b.tester.send(b.now, &[0x2E, 0x03, 0x00, 0x01, 0xF4]).expect("idle");
    let mut got = Vec::new();
    for t in 0..30 {
        let mut frames = Vec::new();
        b.tester.poll(b.now, &mut frames);
        if t % 5 == 1 {
            frames.push(single(FUNCTIONAL_ID, &[0x3E, 0x80]));
        }
        got.extend(b.tick_with(&frames));
    }
    assert_eq!(got, [nrc(0x2E, 0x78), vec![0x6E, 0x03, 0x00]]);
    // Physical too; any other request while busy is still 0x21.
    b.tester.send(b.now, &[0x2E, 0x03, 0x00, 0x01, 0xF4]).expect("idle");
    let mut frames = Vec::new();
    b.tester.poll(b.now, &mut frames);
    assert_eq!(b.tick_with(&frames), [nrc(0x2E, 0x78)]);
    assert!(b.tick_with(&[single(REQUEST_ID, &[0x3E, 0x80])]).is_empty());
    assert_eq!(b.tick_with(&[single(REQUEST_ID, &[0x3E, 0x00])]), [nrc(0x3E, 0x21)]);
    assert_eq!(
        b.tick_with(&[single(REQUEST_ID, &[0x3E, 0x80, 0x00])]),
        [nrc(0x3E, 0x21)],
        "not a keep-alive"
    );
    assert_eq!(b.tick_with(&[single(FUNCTIONAL_ID, &[0x22, 0xF1, 0x86])]), [nrc(0x22, 0x21)]);
    let mut rest = Vec::new();
    for _ in 0..15 {
        rest.extend(b.tick_with(&[]));
    }
    assert_eq!(rest, [vec![0x6E, 0x03, 0x00]]);
    assert_eq!(b.server.uds().session(), server::Session::Extended);
}

#[test]
fn two_requests_in_one_tick_are_both_answered_and_counted_when_sent() {
    let mut b = Bench::new();
    let got =
        b.tick_with(&[single(REQUEST_ID, &[0x22, 0xF1, 0x86]), single(REQUEST_ID, &[0x22, 0x01, 0x02])]);
    assert_eq!(got, [vec![0x62, 0xF1, 0x86, 0x01], vec![0x62, 0x01, 0x02, 0x01]], "both, in order (READY)");
    // A functional and a physical request in one tick.
    let got = b.tick_with(&[single(FUNCTIONAL_ID, &[0x3E, 0x00]), single(REQUEST_ID, &[0x99])]);
    assert_eq!(got, [vec![0x7E, 0x00], nrc(0x99, 0x11)]);
    let c = b.server.counts();
    assert_eq!((c.requests, c.responses, c.negative_responses, c.transport_errors), (4, 4, 1, 0), "{c:?}");
    // A write's 0x78 and a request in the same tick: 0x78, 0x21, then the answer.
    b.unlock();
    let before = b.server.counts();
    let got = b
        .tick_with(&[single(REQUEST_ID, &[0x2E, 0x03, 0x02, 0x01, 0xF4]), single(REQUEST_ID, &[0x3E, 0x00])]);
    assert_eq!(got, [nrc(0x2E, 0x78), nrc(0x3E, 0x21)]);
    let mut rest = Vec::new();
    for _ in 0..15 {
        rest.extend(b.tick_with(&[]));
    }
    assert_eq!(rest, [vec![0x6E, 0x03, 0x02]]);
    let c = b.server.counts();
    assert_eq!((c.requests - before.requests, c.responses - before.responses), (2, 2), "the 0x78 is not one");
    // A multi-frame answer still waiting for flow control when the next
    // request comes: its first frame went out, the rest is abandoned (the
    // tester asked something else), and it is not counted as answered.
    let before = b.server.counts();
    let got =
        b.tick_with(&[single(REQUEST_ID, &[0x22, 0xF1, 0x90]), single(REQUEST_ID, &[0x22, 0xF1, 0x86])]);
    assert_eq!(got, [vec![0x62, 0xF1, 0x86, 0x03]]);
    let c = b.server.counts();
    assert_eq!(
        (
            c.requests - before.requests,
            c.responses - before.responses,
            c.transport_errors - before.transport_errors
        ),
        (2, 1, 1),
        "{c:?}"
    );
}

#[test]
fn an_ecu_reset_keeps_the_runs_safe_entry_count() {
    let mut b = Bench::new();
    b.speed = 25.0;
    b.run(200);
    b.mcu_silent = true;
    b.run(3);
    assert_eq!((b.vcu.state(), b.vcu.safe_entries()), (crate::state::VcuState::Safe, 1));
    b.mcu_silent = false;
    b.speed = 0.0;
    b.run(5);
    assert_eq!(b.server.counts().ecu_resets, 0);
    assert_eq!(b.exchange(&[0x11, 0x01], false, 1), [vec![0x51, 0x01]]);
    assert_eq!(b.server.counts().ecu_resets, 1, "counted for the node report");
    assert_eq!(b.vcu.state(), crate::state::VcuState::Init, "restarted");
    assert_eq!(b.vcu.safe_entries(), 1, "the run's count survives the reset");
    b.run(5);
    assert_eq!(b.vcu.state(), crate::state::VcuState::Drive);
    b.mcu_silent = true;
    b.run(3);
    assert_eq!(b.vcu.safe_entries(), 2, "and goes on counting");
}

#[test]
fn ki_zero_clears_the_integral_so_kp_0_ki_0_lets_go_of_the_pedals() {
    let mut b = Bench::new();
    b.unlock();
    b.speed = 10.0;
    b.run(200);
    // Kp 0 and Ki 1.0 (raw 1000): integral action alone, the throttle winds up to 100 %.
    assert_eq!(b.request(&[0x2E, 0x03, 0x00, 0x00, 0x00]), [0x6E, 0x03, 0x00]);
    assert_eq!(b.request(&[0x2E, 0x03, 0x01, 0x03, 0xE8]), [0x6E, 0x03, 0x01]);
    b.run(100);
    assert_eq!(&b.request(&[0x22, 0x01, 0x04])[3..], &[0x27, 0x10, 0, 0], "throttle 100 %");
    // Another non-zero Ki: bumpless, the integral (and the pedal) kept.
    assert_eq!(b.request(&[0x2E, 0x03, 0x01, 0x01, 0xF4]), [0x6E, 0x03, 0x01]);
    assert_eq!(&b.request(&[0x22, 0x01, 0x04])[3..], &[0x27, 0x10, 0, 0]);
    // Ki 0: no integral action; with Kp 0 both pedals are let go.
    assert_eq!(b.request(&[0x2E, 0x03, 0x01, 0x00, 0x00]), [0x6E, 0x03, 0x01]);
    assert_eq!(b.vcu.driver_gains(), (0.0, 0.0));
    assert_eq!(&b.request(&[0x22, 0x01, 0x04])[3..], &[0, 0, 0, 0], "no pedal with Kp 0, Ki 0");
}
