//! The model inside an exported FMU: the plant or VCU *node* of the bench,
//! fed with frames built from the FMU's inputs and read back into outputs.
//!
//! Wrapping the node rather than the bare core keeps everything the bench
//! does on the way: E2E, the MCU's safe-torque-off and resume policy, the
//! ESC's brake timeout, the DBC quantisation and clamping of every published
//! value. A `doStep` of `n * 10 ms` is `n` ticks of the node with the inputs
//! held, so the FMU's results are the library's for the same inputs.
//!
//! Timing, as on the bench: the plant's tick `k` integrates over the 10 ms
//! before it with the commands it held, then reads the commands of the VCU's
//! tick `k - 1`; the VCU's tick `k` reads the plant's tick `k`. So a master
//! steps the plant first and hands its outputs to the VCU before the VCU's
//! step (Gauss-Seidel), and the pair reproduces `evsil run`. The plant reads
//! no commands at initialisation (tick 0, as on the bench); the VCU reads the
//! inputs set during initialisation.
//!
//! SecOC: the plant FMU's command frames are authenticated with the keys of
//! the scenario it was exported with (default: the insecure test keys), as
//! the native VCU sends them ([`crate::auth::Signer`]), so the plant node
//! inside verifies and applies them.

use crate::auth::Signer;
use crate::signals::{self, FrameBuildError};
use crate::vars::{Causality, Source, VarDef, VarType, Variables};
use evsil_dbc::e2e::E2eSender;
use evsil_dbc::network::Side;
use evsil_dbc::{CanFrame, CanId, MessageDef, Node, RxFrame, SignalDef, Tick, Timestamp, TICK};
use evsil_ecu::{VcuNode, VcuScenario};
use evsil_plant::{PlantNode, PlantScenario};
use evsil_scenario::NodeSource;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The tick, s.
pub const TICK_S: f64 = 0.01;

/// What the FMU's resources say: which side, built from which scenario.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FmuConfig {
    /// `plant` or `vcu`.
    pub side: String,
    /// The scenario's name (for the model name and messages).
    pub scenario_name: String,
    /// The scenario's TOML text (empty: the defaults).
    pub scenario: String,
    /// The instantiation token (GUID) of the model description it was exported with.
    pub token: String,
}

/// Why the model cannot be set up or stepped.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// The configuration names no side.
    #[error("side {0:?}: must be plant or vcu")]
    Side(String),
    /// The scenario text is not valid TOML or has invalid sections.
    #[error("scenario {name}: {why}")]
    Scenario {
        /// Its name.
        name: String,
        /// What is wrong.
        why: String,
    },
    /// The node could not be built from the scenario and parameters.
    #[error(transparent)]
    Node(#[from] evsil_scenario::ScenarioError),
    /// A step that is not a positive multiple of the tick.
    #[error("communication step {0} s: must be a positive multiple of 0.01 s (the bench's tick)")]
    StepSize(f64),
    /// A frame could not be built from the inputs.
    #[error(transparent)]
    Frame(#[from] FrameBuildError),
    /// The scenario's SecOC keys cannot authenticate the frames fed to the node.
    #[error("scenario {name}: [secoc]: {source}")]
    Secoc {
        /// The scenario.
        name: String,
        /// Why.
        source: evsil_dbc::secoc::SecocError,
    },
    /// A value reference the FMU does not have.
    #[error("value reference {0}: no such variable")]
    UnknownVr(u32),
    /// The variable has another type.
    #[error("variable {name}: is {actual}, not {asked}")]
    Type {
        /// The variable.
        name: String,
        /// Its type.
        actual: &'static str,
        /// The type of the call.
        asked: &'static str,
    },
    /// Setting a variable that cannot be set now.
    #[error("variable {name}: a {causality} cannot be set {when}")]
    NotSettable {
        /// The variable.
        name: String,
        /// Its causality.
        causality: &'static str,
        /// When.
        when: &'static str,
    },
    /// Not yet initialised.
    #[error("the model is not initialised (call exitInitializationMode first)")]
    NotInitialised,
}

/// Parses a side's name.
pub fn parse_side(s: &str) -> Result<Side, ModelError> {
    Side::from_name(s).ok_or_else(|| ModelError::Side(s.to_string()))
}

fn bad(name: &str, why: impl std::fmt::Display) -> ModelError {
    ModelError::Scenario { name: name.to_string(), why: why.to_string() }
}

fn scalar_params(section: &'static str, table: &toml::Table, prefixed: bool, out: &mut Vec<VarDef>) {
    for (k, v) in table {
        if let Some(p) = crate::vars::parameter(section, k, v, prefixed) {
            out.push(p);
        }
    }
}

/// The FMU parameters of `side` with start values from the scenario: the
/// plant's seed-named scalar parameters (`SOCIni`, `CVW`, ...), the VCU's
/// `driver.*`, `cycle.*` and `vcu.*` numbers.
pub fn parameters(side: Side, scenario_name: &str, text: &str) -> Result<Vec<VarDef>, ModelError> {
    let mut out = Vec::new();
    match side {
        Side::Plant => {
            let view = PlantScenario::parse(text).map_err(|e| bad(scenario_name, e.message()))?;
            if view.plant.params.is_some() {
                return Err(bad(
                    scenario_name,
                    "[plant] params = FILE: an exported FMU carries single-key overrides only; put the keys into [plant]",
                ));
            }
            let mut base: toml::Table = toml::from_str(evsil_plant::params::DEFAULT_PARAMS_TOML)
                .map_err(|e| bad(scenario_name, e.message()))?;
            for (k, v) in &view.plant.overrides {
                base.insert(k.clone(), v.clone());
            }
            scalar_params("plant", &base, false, &mut out);
        }
        Side::Vcu => {
            let view = VcuScenario::parse(text).map_err(|e| bad(scenario_name, e.message()))?;
            scalar_params("driver", &table(scenario_name, &view.driver)?, true, &mut out);
            scalar_params("cycle", &table(scenario_name, &view.cycle)?, true, &mut out);
            scalar_params("vcu", &table(scenario_name, &view.vcu)?, true, &mut out);
        }
    }
    Ok(out)
}

/// A configuration struct as a TOML table.
fn table<T: serde::Serialize>(scenario_name: &str, v: &T) -> Result<toml::Table, ModelError> {
    toml::Table::try_from(v).map_err(|e| bad(scenario_name, e))
}

/// The node inside.
#[derive(Debug)]
enum SideNode {
    Plant(Box<PlantNode>),
    Vcu(Box<VcuNode>),
}

impl SideNode {
    fn tick(&mut self, tick: &Tick, rx: &[RxFrame], tx: &mut Vec<CanFrame>) {
        match self {
            Self::Plant(n) => n.tick(tick, rx, tx),
            Self::Vcu(n) => n.tick(tick, rx, tx),
        }
    }
}

/// An input message: the peer's frame the node is fed each tick.
#[derive(Debug, Clone)]
struct Feed {
    def: &'static MessageDef,
    sender: E2eSender,
    /// Signal name and value reference of the inputs it carries.
    inputs: Vec<(&'static str, usize)>,
}

/// The exported model: a node and its variables.
#[derive(Debug)]
pub struct Model {
    side: Side,
    config: FmuConfig,
    dir: PathBuf,
    vars: Variables,
    values: Vec<f64>,
    feeds: Vec<Feed>,
    outs: Vec<(CanId, &'static SignalDef, usize)>,
    node: Option<SideNode>,
    /// Authenticates the fed frames (set at initialisation, from the scenario's keys).
    signer: Option<Signer>,
    /// The fed frames of one tick.
    fed: Vec<CanFrame>,
    /// Index of the last tick run.
    k: u64,
    rx: Vec<RxFrame>,
    tx: Vec<CanFrame>,
}

impl Model {
    /// The model a configuration describes; `dir` is its resources folder
    /// (relative paths of the scenario start there).
    pub fn new(config: FmuConfig, dir: &Path) -> Result<Self, ModelError> {
        let side = parse_side(&config.side)?;
        let vars = Variables::new(side, parameters(side, &config.scenario_name, &config.scenario)?);
        let values = vars.list.iter().map(|v| v.start).collect();
        let mut feeds = Vec::new();
        for def in signals::read_messages(side) {
            let inputs = vars
                .list
                .iter()
                .enumerate()
                .filter_map(|(i, v)| match &v.source {
                    Source::Signal(r) if v.causality == Causality::Input && r.message.id == def.id => {
                        Some((r.signal.name, i))
                    }
                    _ => None,
                })
                .collect();
            feeds.push(Feed { def, sender: E2eSender::new(), inputs });
        }
        let outs = vars
            .list
            .iter()
            .enumerate()
            .filter_map(|(i, v)| match &v.source {
                Source::Signal(r) if v.causality == Causality::Output => Some((r.message.id, r.signal, i)),
                _ => None,
            })
            .collect();
        Ok(Self {
            side,
            config,
            dir: dir.to_path_buf(),
            vars,
            values,
            feeds,
            outs,
            node: None,
            signer: None,
            fed: Vec::with_capacity(8),
            k: 0,
            rx: Vec::with_capacity(8),
            tx: Vec::with_capacity(16),
        })
    }

    /// Which side.
    pub fn side(&self) -> Side {
        self.side
    }

    /// The configuration.
    pub fn config(&self) -> &FmuConfig {
        &self.config
    }

    /// The variables (index = value reference).
    pub fn variables(&self) -> &Variables {
        &self.vars
    }

    /// Scenario time of the last tick, s.
    pub fn time(&self) -> f64 {
        self.k as f64 * TICK_S
    }

    /// True once initialised.
    pub fn initialised(&self) -> bool {
        self.node.is_some()
    }

    fn var(&self, vr: u32) -> Result<&VarDef, ModelError> {
        self.vars.list.get(vr as usize).ok_or(ModelError::UnknownVr(vr))
    }

    fn check_type(v: &VarDef, asked: VarType) -> Result<(), ModelError> {
        if v.ty == asked {
            return Ok(());
        }
        let name = |t: VarType| match t {
            VarType::Real => "Real/Float64",
            VarType::Integer => "Integer/Int32",
        };
        Err(ModelError::Type { name: v.name.clone(), actual: name(v.ty), asked: name(asked) })
    }

    /// A variable's value, read as `ty`.
    pub fn get(&self, vr: u32, ty: VarType) -> Result<f64, ModelError> {
        let v = self.var(vr)?;
        Self::check_type(v, ty)?;
        if matches!(v.source, Source::Time) {
            return Ok(self.time());
        }
        Ok(self.values[vr as usize])
    }

    /// Sets a variable (inputs at any time, parameters before initialisation).
    pub fn set(&mut self, vr: u32, ty: VarType, value: f64) -> Result<(), ModelError> {
        let init = self.initialised();
        let v = self.var(vr)?;
        Self::check_type(v, ty)?;
        let refuse = |causality: &'static str, when: &'static str| ModelError::NotSettable {
            name: v.name.clone(),
            causality,
            when,
        };
        match v.causality {
            Causality::Input => {}
            Causality::Parameter if !init => {}
            Causality::Parameter => return Err(refuse("parameter", "after initialisation")),
            Causality::Output => return Err(refuse("output", "at all")),
            Causality::Independent => return Err(refuse("independent variable", "at all")),
        }
        self.values[vr as usize] = value;
        Ok(())
    }

    /// The scenario with the parameters' values written in.
    fn scenario_with_parameters(&self) -> Result<String, ModelError> {
        let name = &self.config.scenario_name;
        let mut doc: toml::Table =
            toml::from_str(&self.config.scenario).map_err(|e| bad(name, e.message()))?;
        for (i, v) in self.vars.list.iter().enumerate() {
            let Source::Scenario { section, key, integer } = &v.source else { continue };
            let value = self.values[i];
            let value =
                if *integer { toml::Value::Integer(value.round() as i64) } else { toml::Value::Float(value) };
            let entry =
                doc.entry(section.to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
            match entry {
                toml::Value::Table(t) => {
                    t.insert(key.clone(), value);
                }
                _ => return Err(bad(name, format!("{section} is not a table"))),
            }
        }
        toml::to_string(&doc).map_err(|e| bad(name, e))
    }

    /// Builds the node from the scenario and the parameters and runs tick 0.
    pub fn initialise(&mut self) -> Result<(), ModelError> {
        let text = self.scenario_with_parameters()?;
        let source = NodeSource::from_text(
            text,
            self.dir.clone(),
            format!("FMU scenario {}", self.config.scenario_name),
        );
        let (keys, _) = source.secoc()?;
        let signer = Signer::new(&keys)
            .map_err(|source| ModelError::Secoc { name: self.config.scenario_name.clone(), source })?;
        self.signer = Some(signer);
        self.node = Some(match self.side {
            Side::Plant => SideNode::Plant(Box::new(source.plant(None)?)),
            Side::Vcu => SideNode::Vcu(Box::new(source.vcu()?)),
        });
        self.k = 0;
        self.tick()
    }

    /// How many ticks a communication step of `h` s is.
    pub fn ticks_in(h: f64) -> Result<u64, ModelError> {
        let n = (h / TICK_S).round();
        if !(h.is_finite() && n >= 1.0 && (n * TICK_S - h).abs() <= 1e-9 * h.max(1.0)) {
            return Err(ModelError::StepSize(h));
        }
        Ok(n as u64)
    }

    /// One communication step of `h` s (a positive multiple of 10 ms).
    pub fn do_step(&mut self, h: f64) -> Result<(), ModelError> {
        let n = Self::ticks_in(h)?;
        if self.node.is_none() {
            return Err(ModelError::NotInitialised);
        }
        for _ in 0..n {
            self.k += 1;
            self.tick()?;
        }
        Ok(())
    }

    fn tick(&mut self) -> Result<(), ModelError> {
        let k = self.k;
        let now = TICK * k as u32;
        let tick = Tick { index: k, now, dt: if k == 0 { Duration::ZERO } else { TICK }, ..Tick::default() };
        self.rx.clear();
        self.fed.clear();
        // The plant reads no commands at tick 0: on the bench the VCU has not spoken yet.
        if self.side == Side::Vcu || k > 0 {
            let Some(signer) = self.signer.as_mut() else { return Err(ModelError::NotInitialised) };
            let values = &self.values;
            for feed in &mut self.feeds {
                let inputs = &feed.inputs;
                let value = |s: &'static SignalDef| {
                    inputs.iter().find(|(n, _)| *n == s.name).map(|(_, i)| values[*i])
                };
                let frame = signals::build_frame(feed.def, value, Some(&mut feed.sender))?;
                signer.push(frame, &mut self.fed)?;
            }
            let at = Timestamp(now.as_nanos() as u64);
            self.rx.extend(self.fed.iter().map(|f| RxFrame::new(at, *f)));
        }
        self.tx.clear();
        let Some(node) = self.node.as_mut() else { return Err(ModelError::NotInitialised) };
        node.tick(&tick, &self.rx, &mut self.tx);
        for f in &self.tx {
            for (id, sig, i) in &self.outs {
                if *id == f.id() {
                    self.values[*i] = sig.decode_phys(f.data());
                }
            }
        }
        match node {
            SideNode::Plant(p) => {
                let o = *p.outputs();
                for (i, v) in self.vars.list.iter().enumerate() {
                    if let Source::Plant(f) = v.source {
                        self.values[i] = f(&o);
                    }
                }
            }
            SideNode::Vcu(n) => {
                if let Some(o) = n.last_outputs() {
                    for (i, v) in self.vars.list.iter().enumerate() {
                        if let Source::Vcu(f) = v.source {
                            self.values[i] = f(o);
                        }
                    }
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model(side: &str, scenario: &str) -> Result<Model, ModelError> {
        let cfg = FmuConfig {
            side: side.into(),
            scenario_name: "test".into(),
            scenario: scenario.into(),
            token: String::new(),
        };
        Model::new(cfg, Path::new("."))
    }

    #[test]
    fn step_sizes_are_multiples_of_the_tick() {
        assert_eq!(Model::ticks_in(0.01).ok(), Some(1));
        assert_eq!(Model::ticks_in(0.1).ok(), Some(10));
        assert_eq!(Model::ticks_in(1.0).ok(), Some(100));
        for bad in [0.0, 0.005, 0.015, -0.01, f64::NAN] {
            assert!(Model::ticks_in(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn the_plant_moves_with_drive_and_torque() -> Result<(), ModelError> {
        let mut m = model("plant", "")?;
        let vr =
            |m: &Model, n: &str| m.variables().by_name(n).map(|(i, _)| i).ok_or(ModelError::UnknownVr(0));
        m.initialise()?;
        let (mode, torque, speed) = (vr(&m, "MotorMode")?, vr(&m, "MotorTorqueReq")?, vr(&m, "speed_kmh")?);
        m.set(mode, VarType::Integer, 1.0)?;
        m.set(torque, VarType::Real, 200.0)?;
        m.do_step(1.0)?;
        assert!(m.get(speed, VarType::Real)? > 5.0);
        assert!(m.get(speed, VarType::Integer).is_err());
        Ok(())
    }

    #[test]
    fn the_plant_moves_with_the_scenarios_keys() -> Result<(), Box<dyn std::error::Error>> {
        // The fed commands are signed with the scenario's keys, which the plant node inside verifies.
        let dir = tempfile::tempdir()?;
        let keys = dir.path().join("keys.txt");
        std::fs::write(
            &keys,
            "VCU_MotorCmd = 000102030405060708090a0b0c0d0e0f\n\
             VCU_BrakeCmd = 101112131415161718191a1b1c1d1e1f\n\
             VCU_Status = 202122232425262728292a2b2c2d2e2f\n",
        )?;
        let mut m = model("plant", &format!("[secoc]\nkeys = {:?}\nrequire_keys = true\n", keys.display()))?;
        m.initialise()?;
        let vr = |n: &str| m.variables().by_name(n).map(|(i, _)| i).ok_or(ModelError::UnknownVr(0));
        let (mode, torque, speed) = (vr("MotorMode")?, vr("MotorTorqueReq")?, vr("speed_kmh")?);
        m.set(mode, VarType::Integer, 1.0)?;
        m.set(torque, VarType::Real, 200.0)?;
        m.do_step(1.0)?;
        assert!(m.get(speed, VarType::Real)? > 5.0);
        Ok(())
    }

    #[test]
    fn parameters_come_from_the_scenario() -> Result<(), ModelError> {
        let m = model("plant", "[plant]\nSOCIni = 55.0\n")?;
        let (_, p) = m.variables().by_name("SOCIni").ok_or(ModelError::UnknownVr(0))?;
        assert_eq!((p.causality, p.start), (Causality::Parameter, 55.0));
        let m = model("vcu", "[driver]\nkp = 7.0\n")?;
        let (_, p) = m.variables().by_name("driver.kp").ok_or(ModelError::UnknownVr(0))?;
        assert_eq!(p.start, 7.0);
        Ok(())
    }
}
