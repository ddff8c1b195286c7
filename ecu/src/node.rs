//! `VcuNode`: the VCU on the network. Plant frames in, command frames out,
//! once per tick, as an [`evsil_dbc::Node`].
//!
//! Per tick: every received frame is classified (plant message, the VCU's
//! own ID, bench-only `SIL_` frame, unknown); plant messages go through one
//! E2E checker each and are decoded; then every checker ends its receive
//! cycle (timeouts), [`Vcu::step`] runs at `tick.now`, and the node sends
//! `VCU_MotorCmd`, `VCU_BrakeCmd`, `VCU_Status` (E2E protected, values
//! clamped into their DBC range), plus `SIL_VcuStats` and `SIL_VcuRejects`
//! on every 100th tick (index 0, 100, 200, ...). The shell sends
//! `SIL_TickAck`. `SIL_` frames are ignored: the VCU never sees ground truth.

use crate::config::{ConfigError, DriverConfig, VcuConfig};
use crate::cycle::DriveCycle;
use crate::monitor::LinkStatus;
use crate::vcu::{BmsValues, EscValues, McuValues, Vcu, VcuInputs, VcuOutputs};
use evsil_dbc::e2e::{E2eChecker, E2eConfig, E2eSender, E2eStatus};
use evsil_dbc::msg::{self, defs};
use evsil_dbc::{CanFrame, Message, MessageDef, Node, RxFrame, SignalDef, Tick};

/// Ticks between two `SIL_VcuStats` / `SIL_VcuRejects` frames (1 s).
pub const STATS_PERIOD_TICKS: u64 = 100;

/// What the node has counted since it started.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct NodeCounters {
    /// Frames with the ID of `MCU_State` (valid or not).
    pub rx_mcu_state: u64,
    /// Frames with the ID of `BMS_State`.
    pub rx_bms_state: u64,
    /// Frames with the ID of `ESC_State`.
    pub rx_esc_state: u64,
    /// Plant frames accepted (E2E OK and decoded).
    pub accepted: u64,
    /// Plant frames rejected with E2E CRC_ERROR (bad CRC or wrong length).
    pub rejected_crc: u64,
    /// Of those, frames whose length differs from the DBC.
    pub rejected_length: u64,
    /// Plant frames rejected as REPEATED.
    pub rejected_repeated: u64,
    /// Plant frames rejected as WRONG_SEQUENCE.
    pub rejected_wrong_sequence: u64,
    /// Plant frames with a correct CRC but an undefined value.
    pub rejected_content: u64,
    /// Receive cycles that ended in TIMEOUT, summed over the three messages.
    pub timeout_cycles: u64,
    /// Frames with an ID the network does not define.
    pub unknown_id: u64,
    /// Remote and error frames.
    pub non_data: u64,
    /// Frames with an ID the VCU itself sends (echo or spoofing).
    pub own_id: u64,
    /// Bench-only `SIL_` frames (ignored).
    pub sil_ignored: u64,
    /// Frames the node failed to encode (a bug: reported, the frame is dropped).
    pub encode_errors: u64,
    /// Frames sent by this node.
    pub sent: u64,
}

/// One received plant message: its checker, latest value and this cycle's status.
#[derive(Debug, Clone)]
struct PlantRx<T> {
    checker: E2eChecker,
    latest: Option<T>,
    link: LinkStatus,
}

impl<T> PlantRx<T> {
    fn new(def: &'static MessageDef, cfg: E2eConfig) -> Self {
        Self { checker: E2eChecker::new(def, cfg), latest: None, link: LinkStatus::default() }
    }

    /// Checks and decodes one frame, keeping its value if valid.
    fn receive<M>(&mut self, frame: &CanFrame, c: &mut NodeCounters)
    where
        M: Message,
        T: for<'a> From<&'a M>,
    {
        match self.checker.check(frame) {
            E2eStatus::Ok => match M::decode(frame) {
                Ok(m) => {
                    self.latest = Some(T::from(&m));
                    self.link.valid_frames = self.link.valid_frames.saturating_add(1);
                    c.accepted += 1;
                }
                Err(e) => {
                    tracing::debug!(error = %e, "plant frame with valid CRC but undecodable content");
                    self.link.crc_errors = self.link.crc_errors.saturating_add(1);
                    c.rejected_content += 1;
                }
            },
            E2eStatus::CrcError => {
                self.link.crc_errors = self.link.crc_errors.saturating_add(1);
                c.rejected_crc += 1;
                if frame.len() != usize::from(self.checker.def().dlc) {
                    c.rejected_length += 1;
                }
            }
            E2eStatus::Repeated => {
                self.link.sequence_errors = self.link.sequence_errors.saturating_add(1);
                c.rejected_repeated += 1;
            }
            E2eStatus::WrongSequence | E2eStatus::Timeout => {
                self.link.sequence_errors = self.link.sequence_errors.saturating_add(1);
                c.rejected_wrong_sequence += 1;
            }
        }
    }

    /// Ends the receive cycle and returns what it saw.
    fn end_cycle(&mut self, c: &mut NodeCounters) -> LinkStatus {
        let mut link = self.link;
        link.timed_out = self.checker.end_cycle() == E2eStatus::Timeout;
        if link.timed_out {
            c.timeout_cycles += 1;
            // A peer that comes back after a silence restarts its sequence:
            // its first frame is accepted, not a WRONG_SEQUENCE.
            self.checker.reset_sequence();
        }
        self.link = LinkStatus::default();
        link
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
    ranges: Ranges,
    counters: NodeCounters,
    last: Option<VcuOutputs>,
    finished: bool,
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
            ranges,
            counters: NodeCounters::default(),
            last: None,
            finished: false,
        }
    }

    /// The VCU inside.
    pub fn vcu(&self) -> &Vcu {
        &self.vcu
    }

    /// What the VCU decided in the last tick.
    pub fn last_outputs(&self) -> Option<&VcuOutputs> {
        self.last.as_ref()
    }

    /// The node's counters.
    pub fn node_counters(&self) -> &NodeCounters {
        &self.counters
    }

    fn classify(&mut self, frame: &CanFrame) {
        let c = &mut self.counters;
        let id = frame.id();
        // Remote and error frames carry no signal values: never plant data.
        if !frame.is_data() {
            c.non_data += 1;
            return;
        }
        if id == defs::MCU_STATE.id {
            c.rx_mcu_state += 1;
            self.mcu.receive::<msg::McuState>(frame, c);
        } else if id == defs::BMS_STATE.id {
            c.rx_bms_state += 1;
            self.bms.receive::<msg::BmsState>(frame, c);
        } else if id == defs::ESC_STATE.id {
            c.rx_esc_state += 1;
            self.esc.receive::<msg::EscState>(frame, c);
        } else {
            match msg::MESSAGES.iter().find(|m| m.id == id) {
                Some(m) if m.transmitter == "VCU" => c.own_id += 1,
                Some(m) if m.name.starts_with("SIL_") => c.sil_ignored += 1,
                // Defined, but neither the VCU's input nor bench-only.
                Some(_) | None => c.unknown_id += 1,
            }
        }
    }

    fn send_protected<M: Message>(
        msg: &M,
        sender: &mut E2eSender,
        counters: &mut NodeCounters,
        tx: &mut Vec<CanFrame>,
    ) {
        match msg.encode() {
            Ok(mut f) => match sender.protect(M::DEF, &mut f) {
                Ok(()) => {
                    tx.push(f);
                    counters.sent += 1;
                }
                Err(e) => {
                    tracing::error!(error = %e, "cannot protect {}", M::DEF.name);
                    counters.encode_errors += 1;
                }
            },
            Err(e) => {
                tracing::error!(error = %e, "cannot encode {}", M::DEF.name);
                counters.encode_errors += 1;
            }
        }
    }

    fn send_plain<M: Message>(msg: &M, counters: &mut NodeCounters, tx: &mut Vec<CanFrame>) {
        match msg.encode() {
            Ok(f) => {
                tx.push(f);
                counters.sent += 1;
            }
            Err(e) => {
                tracing::error!(error = %e, "cannot encode {}", M::DEF.name);
                counters.encode_errors += 1;
            }
        }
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
        Self::send_protected(&motor, &mut self.motor_tx, &mut self.counters, tx);
        Self::send_protected(&brake, &mut self.brake_tx, &mut self.counters, tx);
        Self::send_protected(&status, &mut self.status_tx, &mut self.counters, tx);
        // `%` rather than is_multiple_of: the workspace's rust-version is 1.85.
        #[allow(clippy::manual_is_multiple_of)]
        let stats_tick = tick.index % STATS_PERIOD_TICKS == 0;
        if stats_tick {
            let sent_before = tick.frames_sent.wrapping_add((tx.len() - first) as u64);
            let stats = msg::SilVcuStats {
                vcu_frames_sent: sent_before as u32,
                vcu_frames_received: tick.frames_received as u32,
            };
            Self::send_plain(&stats, &mut self.counters, tx);
            let c = &self.counters;
            let rejects = msg::SilVcuRejects {
                vcu_rejected_crc: (c.rejected_crc + c.rejected_content) as u16,
                vcu_rejected_sequence: (c.rejected_repeated + c.rejected_wrong_sequence) as u16,
                vcu_safe_entries: self.vcu.safe_entries() as u16,
                vcu_deadline_misses: tick.deadline_misses as u16,
            };
            Self::send_plain(&rejects, &mut self.counters, tx);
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
        let c = &mut self.counters;
        let inputs = VcuInputs {
            mcu_link: self.mcu.end_cycle(c),
            bms_link: self.bms.end_cycle(c),
            esc_link: self.esc.end_cycle(c),
            mcu: self.mcu.latest,
            bms: self.bms.latest,
            esc: self.esc.latest,
        };
        let out = self.vcu.step(tick.now, tick.dt, &inputs);
        self.emit(tick, &out, tx);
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

    fn counters(&self) -> Vec<(&'static str, u64)> {
        let c = &self.counters;
        vec![
            ("rx_mcu_state", c.rx_mcu_state),
            ("rx_bms_state", c.rx_bms_state),
            ("rx_esc_state", c.rx_esc_state),
            ("accepted", c.accepted),
            ("rejected_crc", c.rejected_crc),
            ("rejected_length", c.rejected_length),
            ("rejected_repeated", c.rejected_repeated),
            ("rejected_wrong_sequence", c.rejected_wrong_sequence),
            ("rejected_content", c.rejected_content),
            ("timeout_cycles", c.timeout_cycles),
            ("safe_entries", self.vcu.safe_entries()),
            ("unknown_id", c.unknown_id),
            ("non_data", c.non_data),
            ("own_id", c.own_id),
            ("sil_ignored", c.sil_ignored),
            ("encode_errors", c.encode_errors),
            ("sent", c.sent),
        ]
    }
}
