//! # evsil-ecu: the VCU under test
//!
//! The vehicle control unit as a pure library: no I/O (except the explicit
//! drive-cycle file loaders), no clock reads, no globals. Time comes in as
//! an argument; the same inputs give the same outputs, bit for bit.
//!
//! * [`cycle`]: drive cycles (NEDC generator, CSV tables, step targets, the
//!   cycle search path);
//! * [`driver`]: the driver model, a PI controller with anti-windup;
//! * [`torque`]: torque arbitration (speed limit taper, rate limit);
//! * [`brake`]: the regenerative / hydraulic brake split;
//! * [`monitor`] and [`state`]: fault detection, the fault memory, the state
//!   machine with its SAFE state;
//! * [`vcu`]: [`Vcu::step`], which ties them together;
//! * [`node`]: [`VcuNode`], the VCU on the CAN network ([`evsil_dbc::Node`]);
//! * [`diag`]: the VCU as a UDS server over ISO-TP (services, DIDs, DTCs);
//! * [`config`]: the `[cycle]`, `[driver]` and `[vcu]` scenario sections.
//!
//! `docs/vcu.md` describes the control laws, states, faults and calibration.

#![forbid(unsafe_code)]

pub mod brake;
pub mod config;
pub mod cycle;
pub mod diag;
pub mod driver;
pub mod monitor;
pub mod node;
pub mod state;
pub mod torque;
pub mod vcu;

pub use config::{
    AntiWindup, ConfigError, CycleConfig, DriverConfig, SafeBrakePolicy, VcuConfig, VcuScenario,
    VcuScenarioError,
};
pub use cycle::{CycleError, CycleInfo, DriveCycle};
pub use monitor::{DiagnosticLog, DiagnosticRecord, FaultCode, FaultFlags, LinkStatus};
pub use node::VcuNode;
pub use state::VcuState;
pub use vcu::{BmsValues, EscValues, McuValues, Vcu, VcuInputs, VcuOutputs};
