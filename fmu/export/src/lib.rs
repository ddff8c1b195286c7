//! # evsil-fmu-export: the shared object inside evsil's FMUs
//!
//! One library implements both the FMI 2.0 (`fmi2*`) and the FMI 3.0
//! (`fmi3*`) co-simulation C APIs around [`evsil_fmu::Model`]; an FMU of
//! either version carries it under its platform folder, and
//! `resources/evsil.toml` says which side and scenario it runs.
//!
//! Safety at the boundary: every entry point checks its pointers for NULL,
//! runs inside `catch_unwind` (a panic is `Fatal`, never an unwind into the
//! importer) and reports errors through the importer's logger.

#![allow(non_snake_case)]

mod fmi2;
mod fmi3;
mod instance;
