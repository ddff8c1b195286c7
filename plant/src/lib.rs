//! # evsil-plant: the vehicle the VCU drives
//!
//! A pure library model of the seed's battery EV (a 2025 BYD Qin L, see
//! `docs/plant.md`): motor with drive and generating characteristics, fixed
//! reducer, wheel, longitudinal dynamics on a graded road, a high-voltage
//! battery with an exact power/voltage solution, and a hydraulic brake with a
//! first-order lag. [`Plant::step`] advances it; no I/O, no clock reads.
//!
//! [`PlantNode`] wraps it as the network's MCU, BMS and ESC: frames in, frames
//! out, once per tick ([`evsil_dbc::Node`]).
//!
//! ```
//! use evsil_plant::{Plant, PlantInputs, PlantParams, Road};
//! use std::time::Duration;
//!
//! let mut plant = Plant::new(&PlantParams::seed_default(), Road::flat()).expect("default parameters");
//! let full = PlantInputs { motor_torque_cmd_nm: 295.0, brake_torque_req_nm: 0.0 };
//! let out = plant.step(Duration::ZERO, Duration::from_millis(10), &full);
//! assert!(out.speed_mps > 0.0);
//! ```

#![forbid(unsafe_code)]

pub mod battery;
pub mod config;
pub mod drivetrain;
pub mod lookup;
pub mod motor;
pub mod node;
pub mod params;
pub mod plant;
pub mod road;
pub mod vehicle;

pub use config::{PlantNodeConfig, PlantScenario, PlantScenarioError, PlantSection};
pub use node::PlantNode;
pub use params::{EfficiencyModel, FieldProblem, ParamError, PlantParams, Problem};
pub use plant::{EnergyCounters, Plant, PlantInputs, PlantOutputs};
pub use road::{Grade, GradeProfileConfig, Road, RoadConfig, RoadError};
