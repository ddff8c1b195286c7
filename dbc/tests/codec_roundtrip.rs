//! Every signal of every message round-trips within half an LSB over its
//! whole range, through the generated typed structs and through the generic
//! `SignalDef` path, and both paths agree bit for bit.

use evsil_dbc::msg::{self, val, MESSAGES};
use evsil_dbc::{Message, MessageDef, SignalDef};
use proptest::prelude::*;
use proptest::test_runner::TestCaseError;

/// How the generated struct holds a signal.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    /// `f64`, physical units.
    Phys,
    /// An unscaled integer or flag.
    Int,
    /// A value-table enum.
    Enum,
}

/// A struct field, as a physical value.
trait Field: Sized + Copy {
    fn from_phys(v: f64) -> Option<Self>;
    fn to_phys(self) -> f64;
}

impl Field for f64 {
    fn from_phys(v: f64) -> Option<Self> {
        Some(v)
    }
    fn to_phys(self) -> f64 {
        self
    }
}

macro_rules! int_field {
    ($($t:ty),*) => {$(
        impl Field for $t {
            fn from_phys(v: f64) -> Option<Self> {
                (v.fract() == 0.0 && v >= <$t>::MIN as f64 && v <= <$t>::MAX as f64).then_some(v as $t)
            }
            fn to_phys(self) -> f64 {
                self as f64
            }
        }
    )*};
}
int_field!(u8, u16, u32);

impl Field for bool {
    fn from_phys(v: f64) -> Option<Self> {
        match v {
            0.0 => Some(false),
            1.0 => Some(true),
            _ => None,
        }
    }
    fn to_phys(self) -> f64 {
        f64::from(u8::from(self))
    }
}

macro_rules! enum_field {
    ($($t:ty),*) => {$(
        impl Field for $t {
            fn from_phys(v: f64) -> Option<Self> {
                <$t>::from_raw(v as u64)
            }
            fn to_phys(self) -> f64 {
                self.raw() as f64
            }
        }
    )*};
}
enum_field!(val::McuState, val::BmsState, val::MotorMode, val::VcuState);

/// A physical value anywhere in the signal's range, its ends included.
fn phys_value(s: &'static SignalDef) -> BoxedStrategy<f64> {
    let (lo, hi) = s.phys_range();
    prop_oneof![1 => Just(lo), 1 => Just(hi), 8 => lo..=hi].boxed()
}

fn int_value(s: &'static SignalDef) -> BoxedStrategy<f64> {
    let (lo, hi) = s.phys_range();
    let (rlo, rhi) = s.raw_limits();
    let lo = (lo.ceil() as i64).max(rlo);
    let hi = (hi.floor() as i64).min(rhi);
    prop_oneof![1 => Just(lo as f64), 1 => Just(hi as f64), 8 => (lo..=hi).prop_map(|v| v as f64)].boxed()
}

fn enum_value(s: &'static SignalDef) -> BoxedStrategy<f64> {
    let raws: Vec<f64> = s.values.iter().map(|(v, _)| *v as f64).collect();
    proptest::sample::select(raws).boxed()
}

fn values_for(def: &'static MessageDef, kinds: &'static [Kind]) -> impl Strategy<Value = Vec<f64>> {
    let strategies: Vec<BoxedStrategy<f64>> = def
        .signals
        .iter()
        .zip(kinds.iter())
        .map(|(s, k)| match k {
            Kind::Phys => phys_value(s),
            Kind::Int => int_value(s),
            Kind::Enum => enum_value(s),
        })
        .collect();
    strategies
}

/// Half an LSB, with room for the last bit of the float arithmetic.
fn half_lsb(s: &SignalDef, v: f64) -> f64 {
    s.factor.abs() * 0.5 * (1.0 + 1e-9) + v.abs() * 4.0 * f64::EPSILON
}

/// The generic path: every signal through `SignalDef::encode_phys` into a
/// zeroed payload.
fn generic_encode(def: &MessageDef, vals: &[f64]) -> Result<Vec<u8>, TestCaseError> {
    let mut data = vec![0u8; usize::from(def.dlc)];
    for (s, v) in def.signals.iter().zip(vals) {
        s.encode_phys(*v, &mut data).map_err(|e| TestCaseError::fail(format!("generic encode: {e}")))?;
    }
    Ok(data)
}

macro_rules! typed_round_trip {
    ($test:ident, $msg:ident, [$($field:ident: $kind:ident),* $(,)?]) => {
        proptest! {
            #![proptest_config(ProptestConfig::with_cases(512))]
            #[test]
            fn $test(vals in values_for(<msg::$msg as Message>::DEF, &[$(Kind::$kind),*])) {
                let def = <msg::$msg as Message>::DEF;
                prop_assert_eq!(def.signals.len(), vals.len(), "the field list must name every signal");
                let mut it = vals.iter().copied();
                let m = msg::$msg {
                    $($field: it.next().and_then(Field::from_phys)
                        .ok_or_else(|| TestCaseError::fail(concat!("no value for ", stringify!($field))))?,)*
                };
                let frame = m.encode().map_err(|e| TestCaseError::fail(format!("typed encode: {e}")))?;
                prop_assert_eq!(frame.id(), def.id);
                prop_assert_eq!(frame.len(), usize::from(def.dlc));
                let back = msg::$msg::decode(&frame).map_err(|e| TestCaseError::fail(format!("typed decode: {e}")))?;
                let got = [$(Field::to_phys(back.$field)),*];
                let generic = def.decode_values(frame.data())
                    .map_err(|e| TestCaseError::fail(format!("generic decode: {e}")))?;
                for (i, s) in def.signals.iter().enumerate() {
                    let (want, have) = (vals[i], got[i]);
                    prop_assert!((have - want).abs() <= half_lsb(s, want),
                        "{}.{}: sent {}, got {} (LSB {})", def.name, s.name, want, have, s.factor);
                    prop_assert_eq!(generic[i].1.to_bits(), have.to_bits(),
                        "{}.{}: generic decode {} differs from typed {}", def.name, s.name, generic[i].1, have);
                }
                prop_assert_eq!(generic_encode(def, &vals)?, frame.data().to_vec(), "generic and typed encoders differ");
                let again = back.encode().map_err(|e| TestCaseError::fail(format!("re-encode: {e}")))?;
                prop_assert_eq!(again, frame, "decode then encode changed the frame");
            }
        }
    };
}

typed_round_trip!(vcu_motor_cmd, VcuMotorCmd, [crc: Int, counter: Int, motor_mode: Enum, motor_torque_req: Phys, freshness: Int, mac: Int]);
typed_round_trip!(vcu_brake_cmd, VcuBrakeCmd, [crc: Int, counter: Int, hyd_brake_torque_req: Phys, freshness: Int, mac: Int]);
typed_round_trip!(vcu_status_auth, VcuStatusAuth, [crc: Int, counter: Int, freshness: Int, mac: Int]);
typed_round_trip!(vcu_status, VcuStatus, [
    crc: Int, counter: Int, vcu_state: Enum, throttle_pedal: Phys, brake_pedal: Phys, target_speed: Phys,
    fault_mcu_timeout: Int, fault_bms_timeout: Int, fault_esc_timeout: Int, fault_e2e_crc: Int,
    fault_e2e_sequence: Int, fault_soc_low: Int, fault_discharge_limit: Int, fault_mcu_safe_off: Int,
]);
typed_round_trip!(mcu_state, McuState, [
    crc: Int, counter: Int, mcu_state: Enum, motor_speed: Phys, motor_torque: Phys,
    motor_torque_max_drive: Phys, motor_torque_max_regen: Phys, motor_power_elec: Phys,
]);
typed_round_trip!(bms_state, BmsState, [
    crc: Int, counter: Int, bms_state: Enum, pack_voltage: Phys, pack_current: Phys, pack_soc: Phys,
    discharge_power_limit: Phys, charge_power_limit: Phys,
]);
typed_round_trip!(esc_state, EscState, [crc: Int, counter: Int, vehicle_speed: Phys, hyd_brake_torque: Phys]);
typed_round_trip!(sil_tick, SilTick, [tick_index: Int, tick_frames: Int, tick_lockstep: Int, tick_end: Int, tick_session: Int]);
typed_round_trip!(sil_tick_ack, SilTickAck, [ack_index: Int, ack_frames: Int, ack_session: Int]);
typed_round_trip!(sil_recorder_ack, SilRecorderAck, [recorder_index: Int, recorder_session: Int]);
typed_round_trip!(sil_plant_truth, SilPlantTruth, [road_grade: Phys, distance: Phys, vehicle_accel: Phys]);
typed_round_trip!(sil_plant_energy, SilPlantEnergy, [battery_energy_out: Phys, battery_energy_in: Phys]);
typed_round_trip!(sil_plant_stats, SilPlantStats, [plant_frames_sent: Int, plant_frames_received: Int]);
typed_round_trip!(sil_plant_rejects, SilPlantRejects, [
    plant_rejected_crc: Int, plant_rejected_sequence: Int, plant_cmd_clamped: Int, plant_deadline_misses: Int,
]);
typed_round_trip!(sil_vcu_stats, SilVcuStats, [vcu_frames_sent: Int, vcu_frames_received: Int]);
typed_round_trip!(sil_vcu_rejects, SilVcuRejects, [
    vcu_rejected_crc: Int, vcu_rejected_sequence: Int, vcu_safe_entries: Int, vcu_deadline_misses: Int,
]);

/// The typed tests above must cover the whole DBC: a message added to the
/// DBC needs a line here.
#[test]
fn every_message_has_a_typed_round_trip() {
    let covered = [
        "VCU_MotorCmd",
        "VCU_BrakeCmd",
        "VCU_Status",
        "VCU_StatusAuth",
        "MCU_State",
        "BMS_State",
        "ESC_State",
        "SIL_Tick",
        "SIL_TickAck",
        "SIL_RecorderAck",
        "SIL_PlantTruth",
        "SIL_PlantEnergy",
        "SIL_PlantStats",
        "SIL_PlantRejects",
        "SIL_VcuStats",
        "SIL_VcuRejects",
    ];
    for def in MESSAGES {
        assert!(
            covered.contains(&def.name),
            "{} has no typed round-trip test in dbc/tests/codec_roundtrip.rs",
            def.name
        );
    }
    assert_eq!(covered.len(), MESSAGES.len());
}

fn any_signal() -> impl Strategy<Value = (&'static MessageDef, &'static SignalDef)> {
    let pairs: Vec<(&'static MessageDef, &'static SignalDef)> =
        MESSAGES.iter().flat_map(|m| m.signals.iter().map(move |s| (*m, s))).collect();
    proptest::sample::select(pairs)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(4096))]

    /// The generic path alone, on a payload full of other bits: the value
    /// comes back within half an LSB and no other bit changes.
    #[test]
    fn generic_signal_round_trip(
        (def, s, v) in any_signal().prop_flat_map(|(d, s)| (Just(d), Just(s), phys_value(s))),
        background in proptest::collection::vec(any::<u8>(), 8),
    ) {
        let n = usize::from(def.dlc);
        let mut data = background[..n].to_vec();
        s.encode_phys(v, &mut data).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let back = s.decode_phys(&data);
        prop_assert!((back - v).abs() <= half_lsb(s, v), "{}.{}: {} came back as {}", def.name, s.name, v, back);
        // Clearing the signal's bits in both payloads leaves them equal.
        let mut a = data.clone();
        let mut b = background[..n].to_vec();
        s.insert_raw(0, &mut a);
        s.insert_raw(0, &mut b);
        prop_assert_eq!(a, b, "{}.{} touched bits outside itself", def.name, s.name);
    }

    /// Values beyond the range are refused, never wrapped into the bits.
    #[test]
    fn out_of_range_is_refused((def, s) in any_signal(), above in any::<bool>(), k in 1.0f64..1e6) {
        let (lo, hi) = s.phys_range();
        let span = (hi - lo).max(s.factor.abs());
        let v = if above { hi + span * 1e-3 * k } else { lo - span * 1e-3 * k };
        let mut data = vec![0u8; usize::from(def.dlc)];
        prop_assert!(s.encode_phys(v, &mut data).is_err(), "{}.{}: {} accepted", def.name, s.name, v);
        prop_assert!(s.encode_phys(f64::NAN, &mut data).is_err());
        let sat = s.saturate(v);
        prop_assert!(s.encode_phys(sat, &mut data).is_ok(), "{}.{}: saturate({}) = {} refused", def.name, s.name, v, sat);
    }
}
