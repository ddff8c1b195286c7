//! `VcuNode`: the VCU on the network. Plant frames in, command frames out,
//! once per tick, as an [`evsil_dbc::Node`].
//!
//! Per tick: every received frame is classified (remote or error frame,
//! plant message, the VCU's own ID, another node's frame such as the
//! bench-only `SIL_` ones, unknown); plant messages go through one
//! [`E2eReceiver`] each (the network's one policy: after a timeout the next
//! frame with a valid CRC re-synchronises, see [`evsil_dbc::e2e`]) and are
//! decoded; then every receiver ends its receive cycle (timeouts), [`Vcu::step`] runs at `tick.now`, and the node sends
//! `VCU_MotorCmd`, `VCU_BrakeCmd`, `VCU_Status` (E2E protected, values
//! clamped into their DBC range; the two commands SecOC authenticated in their
//! bytes 4..7, `VCU_Status` by the `VCU_StatusAuth` sent right after it, see
//! [`evsil_dbc::secoc`]), plus `SIL_VcuStats` and `SIL_VcuRejects`
//! on every 100th tick (index 0, 100, 200, ...). The shell sends
//! `SIL_TickAck`. `SIL_` frames are ignored: the VCU never sees ground truth.
//! A tester's requests (0x7E0, 0x7DF) go to the [`DiagServer`] after the
//! step; its answers (0x7E8) follow the VCU's own frames.

use crate::config::{ConfigError, DriverConfig, VcuConfig};
use crate::cycle::DriveCycle;
use crate::diag::DiagServer;
use crate::monitor::LinkStatus;
use crate::vcu::{BmsValues, EscValues, McuValues, Vcu, VcuInputs, VcuOutputs};
use evsil_dbc::e2e::{CycleResult, E2eConfig, E2eReceiver, E2eSender};
use evsil_dbc::msg::{self, defs};
use evsil_dbc::network::{message_by_id, Side};
use evsil_dbc::node::{
    send, send_auth_pdu, send_authenticated, send_stats, stats_due, NodeStats, Reactions, RxCounts, TxCounts,
};
use evsil_dbc::secoc::{self, KeySet, SecocError, SecocSender};
use evsil_dbc::{CanFrame, FrameKind, Message, MessageDef, Node, RxFrame, SignalDef, Tick};

/// One received plant message: its receiver, latest value and this cycle's status.
#[derive(Debug, Clone)]
struct PlantRx<T> {
    receiver: E2eReceiver,
    latest: Option<T>,
}

impl<T> PlantRx<T> {
    fn new(def: &'static MessageDef, cfg: E2eConfig) -> Self {
        Self { receiver: E2eReceiver::new(def, cfg), latest: None }
    }

    /// Checks and decodes one frame, keeping its value if valid.
    fn receive<M>(&mut self, frame: &CanFrame)
    where
        M: Message,
        T: for<'a> From<&'a M>,
    {
        if let Ok(m) = self.receiver.receive::<M>(frame) {
            self.latest = Some(T::from(&m));
        }
    }

    /// Ends the receive cycle and returns what it saw.
    fn end_cycle(&mut self) -> LinkStatus {
        link_status(&self.receiver.end_cycle())
    }
}

/// What the monitors see of one receive cycle.
fn link_status(c: &CycleResult) -> LinkStatus {
    let n = |v: u64| u32::try_from(v).unwrap_or(u32::MAX);
    LinkStatus {
        valid_frames: n(c.frames.ok),
        crc_errors: n(c.frames.content_errors()),
        sequence_errors: n(c.frames.sequence_errors()),
        timed_out: c.timed_out(),
    }
}

/// The DBC signals the node clamps its values into.
#[derive(Debug, Clone, Copy)]
struct Ranges {
    torque: Option<&'static SignalDef>,
    hyd: Option<&'static SignalDef>,
    throttle: Option<&'static SignalDef>,
    brake: Option<&'static SignalDef>,
    target: Option<&'static SignalDef>,
}

fn clamp_to(sig: Option<&'static SignalDef>, v: f64) -> f64 {
    match sig {
        Some(s) => s.saturate(v),
        None => 0.0,
    }
}

/// The SecOC senders of the three protected messages (`None`: SecOC could
/// not be set up; the message is then not sent at all, see
/// [`evsil_dbc::node::send_authenticated`]).
#[derive(Debug, Clone)]
struct Senders {
    motor: Option<SecocSender>,
    brake: Option<SecocSender>,
    status: Option<SecocSender>,
}

impl Senders {
    fn new(keys: &KeySet) -> Result<Self, SecocError> {
        Ok(Self {
            motor: Some(SecocSender::new(&secoc::MOTOR_CMD, keys)?),
            brake: Some(SecocSender::new(&secoc::BRAKE_CMD, keys)?),
            status: Some(SecocSender::new(&secoc::STATUS, keys)?),
        })
    }

    /// With the documented insecure default keys (the bench's default).
    fn insecure_default() -> Self {
        let ids: Vec<u16> = secoc::keyed_messages().into_iter().map(|(_, id)| id).collect();
        Self::new(&KeySet::insecure_default(&ids)).unwrap_or_else(|e| {
            tracing::error!(error = %e, "SecOC: cannot set up the senders; protected frames will not be sent");
            Self { motor: None, brake: None, status: None }
        })
    }
}

/// The VCU as a network node.
#[derive(Debug, Clone)]
pub struct VcuNode {
    vcu: Vcu,
    mcu: PlantRx<McuValues>,
    bms: PlantRx<BmsValues>,
    esc: PlantRx<EscValues>,
    motor_tx: E2eSender,
    brake_tx: E2eSender,
    status_tx: E2eSender,
    status_auth_tx: E2eSender,
    secoc: Senders,
    ranges: Ranges,
    rx_counts: RxCounts,
    tx_counts: TxCounts,
    last: Option<VcuOutputs>,
    finished: bool,
    /// The UDS server (answers testers on 0x7E0/0x7DF; idle, it sends nothing).
    diag: DiagServer,
}

impl VcuNode {
    /// A node following `cycle` with this driver and calibration.
    pub fn new(cycle: DriveCycle, driver: &DriverConfig, cal: &VcuConfig) -> Result<Self, ConfigError> {
        Ok(Self::from_vcu(Vcu::new(cycle, driver, cal)?))
    }

    /// A node around an existing VCU.
    pub fn from_vcu(vcu: Vcu) -> Self {
        let cal = vcu.calibration();
        let e2e = E2eConfig { max_delta_counter: cal.max_delta_counter, timeout_cycles: cal.timeout_cycles };
        let ranges = Ranges {
            torque: defs::VCU_MOTOR_CMD.signal("MotorTorqueReq"),
            hyd: defs::VCU_BRAKE_CMD.signal("HydBrakeTorqueReq"),
            throttle: defs::VCU_STATUS.signal("ThrottlePedal"),
            brake: defs::VCU_STATUS.signal("BrakePedal"),
            target: defs::VCU_STATUS.signal("TargetSpeed"),
        };
        Self {
            vcu,
            mcu: PlantRx::new(&defs::MCU_STATE, e2e),
            bms: PlantRx::new(&defs::BMS_STATE, e2e),
            esc: PlantRx::new(&defs::ESC_STATE, e2e),
            motor_tx: E2eSender::new(),
            brake_tx: E2eSender::new(),
            status_tx: E2eSender::new(),
            status_auth_tx: E2eSender::new(),
            secoc: Senders::insecure_default(),
            ranges,
            rx_counts: RxCounts::default(),
            tx_counts: TxCounts::default(),
            last: None,
            finished: false,
            diag: DiagServer::default(),
        }
    }

    /// The node authenticating with these keys (default: the documented
    /// insecure test keys). Fails when a protected message has no key.
    pub fn with_secoc_keys(mut self, keys: &KeySet) -> Result<Self, SecocError> {
        self.secoc = Senders::new(keys)?;
        Ok(self)
    }

    /// The VCU inside.
    pub fn vcu(&self) -> &Vcu {
        &self.vcu
    }

    /// The diagnostic server.
    pub fn diag(&self) -> &DiagServer {
        &self.diag
    }

    /// What the VCU decided in the last tick.
    pub fn last_outputs(&self) -> Option<&VcuOutputs> {
        self.last.as_ref()
    }

    fn classify(&mut self, frame: &CanFrame) {
        let c = &mut self.rx_counts;
        let id = frame.id();
        // Remote and error frames carry no signal values: never plant data.
        match frame.kind() {
            FrameKind::Data => {}
            FrameKind::Error => {
                c.error_frames += 1;
                return;
            }
            FrameKind::Remote => {
                c.not_data += 1;
                return;
            }
        }
        if id == defs::MCU_STATE.id {
            self.mcu.receive::<msg::McuState>(frame);
        } else if id == defs::BMS_STATE.id {
            self.bms.receive::<msg::BmsState>(frame);
        } else if id == defs::ESC_STATE.id {
            self.esc.receive::<msg::EscState>(frame);
        } else if DiagServer::is_request(frame) {
            // A tester's request: served by the diagnostic server after the step.
            c.ignored += 1;
        } else {
            match message_by_id(id) {
                Some(m) if Side::of_message(m) == Some(Side::Vcu) => c.own_id += 1,
                // Defined, but not the VCU's input: bench-only SIL_ frames, testers.
                Some(_) => c.ignored += 1,
                None => c.unknown_id += 1,
            }
        }
    }

    /// The E2E counts of the three plant messages, summed.
    fn e2e_total(&self) -> evsil_dbc::e2e::E2eCounts {
        let mut sum = evsil_dbc::e2e::E2eCounts::default();
        for r in [&self.mcu.receiver, &self.bms.receiver, &self.esc.receiver] {
            sum.add(&r.counts());
        }
        sum
    }

    fn emit(&mut self, tick: &Tick, out: &VcuOutputs, tx: &mut Vec<CanFrame>) {
        let r = self.ranges;
        let motor = msg::VcuMotorCmd {
            motor_mode: out.motor_mode,
            motor_torque_req: clamp_to(r.torque, out.motor_torque_req_nm),
            ..Default::default()
        };
        let brake = msg::VcuBrakeCmd {
            hyd_brake_torque_req: clamp_to(r.hyd, out.hyd_brake_req_nm),
            ..Default::default()
        };
        let f = out.faults;
        let status = msg::VcuStatus {
            vcu_state: out.state,
            throttle_pedal: clamp_to(r.throttle, out.pedals.throttle * 100.0),
            brake_pedal: clamp_to(r.brake, out.pedals.brake * 100.0),
            target_speed: clamp_to(r.target, out.target_speed_kmh),
            fault_mcu_timeout: f.mcu_timeout,
            fault_bms_timeout: f.bms_timeout,
            fault_esc_timeout: f.esc_timeout,
            fault_e2e_crc: f.e2e_crc,
            fault_e2e_sequence: f.e2e_sequence,
            fault_soc_low: f.soc_low,
            fault_discharge_limit: f.discharge_limit,
            fault_mcu_safe_off: f.mcu_safe_off,
            ..Default::default()
        };
        let first = tx.len();
        let (n, c) = ("vcu", &mut self.tx_counts);
        send_authenticated(n, &motor, &mut self.motor_tx, self.secoc.motor.as_mut(), tx, c);
        send_authenticated(n, &brake, &mut self.brake_tx, self.secoc.brake.as_mut(), tx, c);
        let before = tx.len();
        send(n, &status, Some(&mut self.status_tx), tx, c);
        // VCU_Status is full: its authenticator follows in VCU_StatusAuth.
        if let Some(sent) = tx.get(before).copied() {
            let auth = msg::VcuStatusAuth::default();
            send_auth_pdu(n, &auth, &sent, &mut self.status_auth_tx, self.secoc.status.as_mut(), tx, c);
        }
        if stats_due(tick) {
            send_stats(
                "vcu",
                Side::Vcu,
                tick,
                first,
                &self.e2e_total(),
                self.vcu.safe_entries(),
                tx,
                &mut self.tx_counts,
            );
        }
    }
}

impl Node for VcuNode {
    fn name(&self) -> &'static str {
        "vcu"
    }

    fn tick(&mut self, tick: &Tick, rx: &[RxFrame], tx: &mut Vec<CanFrame>) {
        for f in rx {
            self.classify(&f.frame);
        }
        let inputs = VcuInputs {
            mcu_link: self.mcu.end_cycle(),
            bms_link: self.bms.end_cycle(),
            esc_link: self.esc.end_cycle(),
            mcu: self.mcu.latest,
            bms: self.bms.latest,
            esc: self.esc.latest,
        };
        let out = self.vcu.step(tick.now, tick.dt, &inputs);
        self.emit(tick, &out, tx);
        // Diagnostics after the VCU's own frames: a tester never delays them.
        self.diag.tick(tick.now, rx, &mut self.vcu, &inputs, &out, tx);
        self.last = Some(out);
        self.finished = self.vcu.cycle_finished(tick.now);
    }

    fn finished(&self) -> bool {
        self.finished
    }

    fn diagnostics(&self) -> Vec<evsil_dbc::Diagnostic> {
        self.vcu()
            .diagnostics()
            .iter()
            .map(|r| evsil_dbc::Diagnostic {
                code: r.code.code(),
                name: r.code.name(),
                first_s: r.first_s,
                last_s: r.last_s,
                count: r.count,
                active: r.active,
            })
            .collect()
    }

    fn dtcs(&self) -> Option<Vec<evsil_dbc::DtcRecord>> {
        Some(self.diag.dtcs().recorded().collect())
    }

    fn stats(&self) -> NodeStats {
        let e2e = [&self.mcu.receiver, &self.bms.receiver, &self.esc.receiver]
            .into_iter()
            .map(|r| (r.def().name.to_string(), r.counts()))
            .collect();
        let reactions = Reactions { safe_state_entries: self.vcu.safe_entries(), ..Reactions::default() };
        NodeStats {
            e2e,
            rx: self.rx_counts,
            tx: self.tx_counts,
            reactions,
            diag: self.diag.counts(),
            ..NodeStats::default()
        }
    }
}
