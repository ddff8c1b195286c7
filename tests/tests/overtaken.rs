//! A tick's result does not depend on how the kernel delivered its frames.
//!
//! Over UDP a sender's frames of one tick sometimes arrive out of the order
//! sent (a frame deferred to the other CPU's backlog is overtaken by the next;
//! more often while nodes poll the bus). The VCU sends `VCU_Status` and then
//! `VCU_StatusAuth`, its SecOC authenticator: delivered the other way round,
//! the plant would check the authenticator against the previous status and
//! reject it. The plant's gate puts the VCU's frames back into the order the
//! VCU stamped them (`evsil_node::protocol::sent`), so the plant computes the
//! same as with frames in order. Without stamps (SocketCAN, a peer that
//! stamps nothing) the order of arrival stays, and the plant rejects: which
//! shows that the order matters, and that this test can fail.

use evsil_dbc::msg::{defs, VcuStatus, VcuStatusAuth};
use evsil_dbc::{CanFrame, Message, Node, Origin, RxFrame, Tick, Timestamp, TICK};
use evsil_ecu::{DriverConfig, VcuConfig, VcuNode};
use evsil_node::protocol::marker::ack_frame;
use evsil_node::protocol::{Gate, Role, Session};
use evsil_plant::{PlantNode, PlantNodeConfig, PlantParams, Road};
use std::time::Duration;

type TestResult = Result<(), Box<dyn std::error::Error>>;

/// How the VCU's frames reach the plant.
#[derive(Clone, Copy, PartialEq)]
enum Delivery {
    /// In the order sent, stamped.
    InOrder,
    /// `VCU_StatusAuth` before `VCU_Status`, every frame stamped in the order sent.
    OvertakenStamped,
    /// The same, without stamps.
    OvertakenUnstamped,
}

/// What the plant did over a run.
struct Seen {
    /// Every frame it sent.
    frames: Vec<CanFrame>,
    /// Its SecOC counts: authenticated, rejected.
    secoc: (u64, u64),
    /// Ticks its gate put back into the order sent.
    reordered: u64,
}

/// What the plant did over `ticks` ticks of the NEDC.
fn run(delivery: Delivery, ticks: u64) -> Result<Seen, Box<dyn std::error::Error>> {
    let mut plant = PlantNode::new(PlantNodeConfig::new(PlantParams::seed_default(), Road::flat()))?;
    let mut vcu =
        VcuNode::new(evsil_ecu::cycle::nedc::nedc(), &DriverConfig::default(), &VcuConfig::default())?;
    let session = Session::DEFAULT;
    let mut gate = Gate::new(Role::Master, session);
    let vcu_addr = Origin::udp(std::net::SocketAddrV4::new(std::net::Ipv4Addr::LOCALHOST, 40001));
    let (mut p_out, mut v_out, mut p_rx) = (Vec::new(), Vec::new(), Vec::new());
    let mut plant_frames = Vec::new();
    for k in 0..ticks {
        let tick = Tick { dt: if k == 0 { Duration::ZERO } else { TICK }, ..Tick::nominal(k) };
        p_out.clear();
        plant.tick(&tick, &p_rx, &mut p_out);
        plant_frames.extend_from_slice(&p_out);
        let v_rx: Vec<RxFrame> = p_out.iter().map(|f| RxFrame::new(Timestamp(0), *f)).collect();
        v_out.clear();
        vcu.tick(&tick, &v_rx, &mut v_out);
        let index = u32::try_from(k)?;
        let ack = ack_frame(session, index, v_out.len()).ok_or("ack frame")?;
        // The VCU's frames as sent, stamped 1 us apart, its ack last.
        let now = k * 10_000_000;
        let mut sent: Vec<RxFrame> = v_out
            .iter()
            .chain(std::iter::once(&ack))
            .enumerate()
            .map(|(i, f)| RxFrame {
                origin: vcu_addr,
                sent: (delivery != Delivery::OvertakenUnstamped).then_some(Timestamp(now + 1_000 * i as u64)),
                ..RxFrame::new(Timestamp(now), *f)
            })
            .collect();
        if delivery != Delivery::InOrder {
            let at = |id| sent.iter().position(|r| r.frame.id() == id);
            if let (Some(s), Some(a)) = (at(VcuStatus::DEF.id), at(VcuStatusAuth::DEF.id)) {
                sent.swap(s, a);
            }
        }
        gate.expect(index);
        for r in sent {
            gate.push(r);
        }
        let release = gate.poll().ok_or("the gate did not release a complete tick")?;
        assert_eq!(release.marker.index, index);
        p_rx = release.frames.into_iter().filter(|r| r.frame.id() != defs::SIL_TICK_ACK.id).collect();
    }
    let sec = plant.secoc_counts();
    Ok(Seen { frames: plant_frames, secoc: (sec.ok, sec.rejected()), reordered: gate.reordered() })
}

#[test]
fn frames_that_overtook_each_other_are_put_back_before_the_plant_sees_them() -> TestResult {
    const TICKS: u64 = 1_500; // 15 s of the NEDC: standstill, pull-away, cruise
    let a = run(Delivery::InOrder, TICKS)?;
    let (ok, rejected) = a.secoc;
    assert!(ok > 3 * (TICKS - 2), "SecOC checked every command and status: {ok}");
    assert_eq!((rejected, a.reordered), (0, 0));

    let b = run(Delivery::OvertakenStamped, TICKS)?;
    assert_eq!(b.secoc, (ok, 0), "the plant's SecOC counts change when frames overtake each other");
    assert_eq!(b.reordered, TICKS, "every tick's frames were put back");
    assert!(b.frames == a.frames, "the plant sent other frames when the VCU's arrived out of order");

    // Without stamps nothing can be put back: the plant rejects the status
    // authenticators (its summary's `secoc_rejected.plant` would differ run
    // to run; the plant's own frames do not depend on VCU_Status).
    let c = run(Delivery::OvertakenUnstamped, TICKS)?;
    assert_eq!(c.reordered, 0);
    let rejected = c.secoc.1;
    assert!(rejected > TICKS / 2, "expected the plant to reject the overtaken status: {rejected} rejected");
    Ok(())
}
