//! Bad FMUs and mappings: each gives a clear error naming the FMU and the
//! variable or call, before the bus is opened.

use evsil_dbc::network::Side;
use evsil_fmu::{ExportSpec, FmiVersion};
use evsil_fmu_host::import::{parse_description, Fmu, FmuError};
use evsil_fmu_host::mapping::{Mapping, MappingError};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;

type Res = Result<(), Box<dyn std::error::Error>>;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn zip_with(path: &Path, files: &[(&str, &[u8])]) -> Res {
    let mut z = zip::ZipWriter::new(std::fs::File::create(path)?);
    for (name, data) in files {
        z.start_file(*name, zip::write::SimpleFileOptions::default())?;
        z.write_all(data)?;
    }
    z.finish()?;
    Ok(())
}

fn exported(side: Side, dir: &Path) -> Result<PathBuf, Box<dyn std::error::Error>> {
    let so = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join("target"))
        .join("release")
        .join(evsil_fmu::package::CDYLIB_NAME);
    let out = dir.join(format!("{}.fmu", side.name()));
    let spec = ExportSpec {
        side,
        version: FmiVersion::V2,
        scenario_name: "defaults".into(),
        scenario: String::new(),
        library: so,
    };
    evsil_fmu::export(&spec, &out)?;
    Ok(out)
}

const MD_CS: &str = r#"<fmiModelDescription fmiVersion="2.0" modelName="m" guid="{g}"><CoSimulation modelIdentifier="m"/>
<ModelVariables>
<ScalarVariable name="VehicleSpeed" valueReference="1" causality="input"><Boolean start="false"/></ScalarVariable>
<ScalarVariable name="MotorTorqueReq" valueReference="2" causality="output"><Real/></ScalarVariable>
</ModelVariables></fmiModelDescription>"#;

#[test]
fn not_a_zip() -> Res {
    let dir = tempfile::tempdir()?;
    let p = dir.path().join("model.fmu");
    std::fs::write(&p, "this is not an archive")?;
    let e = Fmu::load(&p, "vcu").err().ok_or("loaded")?;
    assert!(matches!(e, FmuError::NotZip { .. }), "{e}");
    let msg = e.to_string();
    assert!(msg.contains("model.fmu") && msg.contains("not an FMU"), "{msg}");
    Ok(())
}

#[test]
fn no_binary_for_this_platform() -> Res {
    let dir = tempfile::tempdir()?;
    let p = dir.path().join("win.fmu");
    zip_with(&p, &[("modelDescription.xml", MD_CS.as_bytes()), ("binaries/win64/m.dll", b"MZ")])?;
    let msg = Fmu::load(&p, "vcu").err().ok_or("loaded")?.to_string();
    assert!(
        msg.contains("win.fmu") && msg.contains("binaries/linux64/m.so") && msg.contains("win64"),
        "{msg}"
    );
    Ok(())
}

#[test]
fn no_co_simulation_interface() -> Res {
    let dir = tempfile::tempdir()?;
    let p = dir.path().join("me.fmu");
    let md = r#"<fmiModelDescription fmiVersion="2.0" modelName="m" guid="g"><ModelExchange modelIdentifier="m"/></fmiModelDescription>"#;
    zip_with(&p, &[("modelDescription.xml", md.as_bytes())])?;
    let msg = Fmu::load(&p, "vcu").err().ok_or("loaded")?.to_string();
    assert!(msg.contains("me.fmu") && msg.contains("no co-simulation interface"), "{msg}");
    Ok(())
}

#[test]
fn a_type_mismatch_names_the_variable() -> Res {
    let d = parse_description("typed.fmu", MD_CS)?;
    let e = Mapping::resolve(Side::Vcu, "typed.fmu", &d, None).err().ok_or("mapped")?;
    assert!(matches!(e, MappingError::Mismatch { .. }), "{e}");
    let msg = e.to_string();
    assert!(msg.contains("typed.fmu") && msg.contains("VehicleSpeed") && msg.contains("Boolean"), "{msg}");
    Ok(())
}

#[test]
fn a_mapped_variable_that_is_missing_is_named() -> Res {
    let dir = tempfile::tempdir()?;
    let fmu = exported(Side::Vcu, dir.path())?;
    let f = Fmu::load(&fmu, "vcu")?;
    let map = dir.path().join("map.toml");
    std::fs::write(&map, "[[output]]\nsignal = \"MotorTorqueReq\"\nvariable = \"torque_out\"\n")?;
    let msg =
        Mapping::resolve(Side::Vcu, "vcu.fmu", &f.description, Some(&map)).err().ok_or("mapped")?.to_string();
    assert!(msg.contains("vcu.fmu") && msg.contains("torque_out") && msg.contains("map.toml"), "{msg}");
    // A signal the side does not send, and the wrong side altogether.
    std::fs::write(&map, "[[output]]\nsignal = \"VehicleSpeed\"\nconstant = 1\n")?;
    let msg =
        Mapping::resolve(Side::Vcu, "vcu.fmu", &f.description, Some(&map)).err().ok_or("mapped")?.to_string();
    assert!(msg.contains("VehicleSpeed") && msg.contains("not a signal the vcu sends"), "{msg}");
    let msg =
        Mapping::resolve(Side::Plant, "vcu.fmu", &f.description, None).err().ok_or("mapped")?.to_string();
    assert!(msg.contains("wrong side"), "{msg}");
    Ok(())
}

#[test]
fn an_error_from_do_step_names_the_call_and_carries_the_fmu_message() -> Res {
    let dir = tempfile::tempdir()?;
    let fmu = exported(Side::Plant, dir.path())?;
    let mut f = Fmu::load(&fmu, "plant")?;
    f.enter_initialisation()?;
    f.exit_initialisation()?;
    let msg = f.do_step(0.0, 0.015).err().ok_or("stepped")?.to_string();
    assert!(
        msg.contains("plant.fmu") && msg.contains("doStep") && msg.contains("multiple of 0.01 s"),
        "{msg}"
    );
    Ok(())
}

fn host(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_evsil-fmu-host")).args(args).output().expect("evsil-fmu-host runs")
}

#[test]
fn the_host_process_refuses_a_bad_fmu_at_start_up() -> Res {
    let dir = tempfile::tempdir()?;
    let p = dir.path().join("junk.fmu");
    std::fs::write(&p, [0u8; 64])?;
    let t0 = std::time::Instant::now();
    let out = host(&["--side", "vcu", "--fmu", p.to_str().ok_or("path")?, "--bus", "mem:none"]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("junk.fmu") && err.contains("not an FMU"), "{err}");
    assert!(t0.elapsed().as_secs() < 10);
    Ok(())
}

#[test]
fn a_crashing_fmu_is_named_with_the_call() -> Res {
    let dir = tempfile::tempdir()?;
    let python = root().join(".venv/bin/python");
    let headers = Command::new(&python)
        .args(["-c", "import fmpy, os; print(os.path.join(os.path.dirname(fmpy.__file__), 'c-code'))"])
        .output()?;
    let headers = String::from_utf8(headers.stdout)?.trim().to_string();
    let fmu = dir.path().join("crash.fmu");
    let st = Command::new("bash")
        .arg(root().join("examples/fmu-pi/build.sh"))
        .arg(&headers)
        .arg(&fmu)
        .env("PI_CFLAGS", "-DEVSIL_PI_CRASH")
        .status()?;
    assert!(st.success(), "build.sh failed (needs cc and .venv with fmpy)");
    let out = host(&["--side", "vcu", "--fmu", fmu.to_str().ok_or("path")?, "--bus", "mem:none"]);
    assert_eq!(out.status.code(), Some(3));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("crashed (signal 11)") && err.contains("fmiInstantiate") && err.contains("crash.fmu"),
        "{err}"
    );
    Ok(())
}
