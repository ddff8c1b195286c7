//! The New European Driving Cycle, generated from its definition (UN ECE
//! R83/R101, Annex 4a): four elementary urban cycles (ECE-15, 195 s each)
//! followed by the extra-urban cycle (EUDC, 400 s): 1180 s, 120 km/h maximum.
//!
//! The tables below are the regulation's operation tables: each operation
//! runs for its duration at constant acceleration from the previous
//! operation's end speed to its own. Samples are placed at the operation
//! boundaries, so linear interpolation reproduces the constant accelerations
//! exactly. The trapezoidal distance is 4 x 1014.58 m + 6954.86 m =
//! 11013.2 m (the regulation quotes 4 x 1.013 km + 6.955 km = 11.007 km).

use super::{DriveCycle, Sample};

/// What an operation of the regulation's table is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OperationKind {
    /// Standing still.
    Idle,
    /// Constant acceleration.
    Accelerate,
    /// Constant speed.
    Steady,
    /// Constant deceleration.
    Decelerate,
    /// Deceleration with the clutch disengaged (to standstill).
    DecelerateClutchOpen,
    /// Gear change (speed held, or falling slightly).
    GearChange,
}

/// One row of the operation table.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Operation {
    /// What happens.
    pub kind: OperationKind,
    /// Duration, s.
    pub duration_s: f64,
    /// Speed at the end of the operation, km/h.
    pub speed_to_kmh: f64,
}

const fn op(kind: OperationKind, duration_s: f64, speed_to_kmh: f64) -> Operation {
    Operation { kind, duration_s, speed_to_kmh }
}

use OperationKind::{Accelerate as A, Decelerate as D, DecelerateClutchOpen as C, GearChange as G};
use OperationKind::{Idle as I, Steady as S};

/// The elementary urban cycle (ECE-15): 195 s, 50 km/h maximum.
pub const ECE15: &[Operation] = &[
    op(I, 11.0, 0.0),  // 0-11 s
    op(A, 4.0, 15.0),  // 11-15 s, 1.04 m/s^2
    op(S, 8.0, 15.0),  // 15-23 s
    op(D, 2.0, 10.0),  // 23-25 s, -0.69 m/s^2
    op(C, 3.0, 0.0),   // 25-28 s, -0.92 m/s^2
    op(I, 21.0, 0.0),  // 28-49 s
    op(A, 5.0, 15.0),  // 49-54 s, 0.83 m/s^2
    op(G, 2.0, 15.0),  // 54-56 s
    op(A, 5.0, 32.0),  // 56-61 s, 0.94 m/s^2
    op(S, 24.0, 32.0), // 61-85 s
    op(D, 8.0, 10.0),  // 85-93 s, -0.75 m/s^2
    op(C, 3.0, 0.0),   // 93-96 s, -0.92 m/s^2
    op(I, 21.0, 0.0),  // 96-117 s
    op(A, 5.0, 15.0),  // 117-122 s, 0.83 m/s^2
    op(G, 2.0, 15.0),  // 122-124 s
    op(A, 9.0, 35.0),  // 124-133 s, 0.62 m/s^2
    op(G, 2.0, 35.0),  // 133-135 s
    op(A, 8.0, 50.0),  // 135-143 s, 0.52 m/s^2
    op(S, 12.0, 50.0), // 143-155 s
    op(D, 8.0, 35.0),  // 155-163 s, -0.52 m/s^2
    op(S, 13.0, 35.0), // 163-176 s
    op(G, 2.0, 32.0),  // 176-178 s
    op(D, 7.0, 10.0),  // 178-185 s, -0.86 m/s^2
    op(C, 3.0, 0.0),   // 185-188 s, -0.92 m/s^2
    op(I, 7.0, 0.0),   // 188-195 s
];

/// The extra-urban cycle (EUDC): 400 s, 120 km/h maximum.
pub const EUDC: &[Operation] = &[
    op(I, 20.0, 0.0),   // 0-20 s
    op(A, 5.0, 15.0),   // 20-25 s, 0.83 m/s^2
    op(G, 2.0, 15.0),   // 25-27 s
    op(A, 9.0, 35.0),   // 27-36 s, 0.62 m/s^2
    op(G, 2.0, 35.0),   // 36-38 s
    op(A, 8.0, 50.0),   // 38-46 s, 0.52 m/s^2
    op(G, 2.0, 50.0),   // 46-48 s
    op(A, 13.0, 70.0),  // 48-61 s, 0.43 m/s^2
    op(S, 50.0, 70.0),  // 61-111 s
    op(D, 8.0, 50.0),   // 111-119 s, -0.69 m/s^2
    op(S, 69.0, 50.0),  // 119-188 s
    op(A, 13.0, 70.0),  // 188-201 s, 0.43 m/s^2
    op(S, 50.0, 70.0),  // 201-251 s
    op(A, 35.0, 100.0), // 251-286 s, 0.24 m/s^2
    op(S, 30.0, 100.0), // 286-316 s
    op(A, 20.0, 120.0), // 316-336 s, 0.28 m/s^2
    op(S, 10.0, 120.0), // 336-346 s
    op(D, 16.0, 80.0),  // 346-362 s, -0.69 m/s^2
    op(D, 8.0, 50.0),   // 362-370 s, -1.04 m/s^2
    op(C, 10.0, 0.0),   // 370-380 s, -1.39 m/s^2
    op(I, 20.0, 0.0),   // 380-400 s
];

/// Appends the boundary samples of `ops`, starting at `t0` (where a sample
/// at 0 km/h is already present).
fn append(samples: &mut Vec<Sample>, t0: f64, ops: &[Operation]) -> f64 {
    let mut t = t0;
    for o in ops {
        t += o.duration_s;
        samples.push(Sample { time_s: t, speed_kmh: o.speed_to_kmh });
    }
    t
}

fn build(name: &str, parts: &[&[Operation]]) -> DriveCycle {
    let mut samples = vec![Sample { time_s: 0.0, speed_kmh: 0.0 }];
    let mut t = 0.0;
    for p in parts {
        t = append(&mut samples, t, p);
    }
    // The tables are constants with positive durations and speeds; `new`
    // cannot fail on them, and the fallback keeps this function total.
    DriveCycle::new(name, samples).unwrap_or_else(|_| DriveCycle {
        name: name.to_string(),
        samples: vec![Sample { time_s: 0.0, speed_kmh: 0.0 }, Sample { time_s: t, speed_kmh: 0.0 }],
    })
}

/// NEDC: 4 x ECE-15 + EUDC, 1180 s.
pub fn nedc() -> DriveCycle {
    build("nedc", &[ECE15, ECE15, ECE15, ECE15, EUDC])
}

/// One elementary urban cycle, 195 s.
pub fn ece15() -> DriveCycle {
    build("ece15", &[ECE15])
}

/// The extra-urban cycle alone, 400 s.
pub fn eudc() -> DriveCycle {
    build("eudc", &[EUDC])
}
