//! Loading and stepping a co-simulation FMU (FMI 2.0 or 3.0) through its C
//! API: unzip, read `modelDescription.xml`, load the platform's binary with
//! libloading, bind the functions, instantiate.
//!
//! Every failure is an [`FmuError`] naming the FMU and the file, variable or
//! call. A crash inside the FMU (SIGSEGV, SIGBUS, SIGFPE, SIGILL, SIGABRT)
//! cannot be caught; [`crash_guard`] makes the process say which FMU and
//! which call before it dies.

use libloading::Library;
use std::ffi::{c_char, c_int, c_void, CStr, CString};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicPtr, Ordering};

/// Why an FMU cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum FmuError {
    /// The file cannot be read.
    #[error("FMU {fmu}: cannot read the file")]
    Read {
        /// The FMU.
        fmu: String,
        /// Why.
        source: std::io::Error,
    },
    /// Not a zip archive (or a broken one).
    #[error("FMU {fmu}: not an FMU (an FMU is a zip archive): {source}")]
    NotZip {
        /// The FMU.
        fmu: String,
        /// Why.
        source: zip::result::ZipError,
    },
    /// The archive has no or a bad model description.
    #[error("FMU {fmu}: modelDescription.xml: {why}")]
    Description {
        /// The FMU.
        fmu: String,
        /// What is wrong.
        why: String,
    },
    /// No co-simulation interface.
    #[error("FMU {fmu}: has no co-simulation interface (<CoSimulation> in modelDescription.xml); evsil-fmu-host runs co-simulation FMUs only")]
    NoCoSimulation {
        /// The FMU.
        fmu: String,
    },
    /// No binary for this platform.
    #[error("FMU {fmu}: has no binary for this platform ({expected} is missing{present})")]
    NoBinary {
        /// The FMU.
        fmu: String,
        /// The path inside the archive.
        expected: String,
        /// The platforms it has, if any.
        present: String,
    },
    /// The binary does not load or lacks a function.
    #[error("FMU {fmu}: {what}")]
    Load {
        /// The FMU.
        fmu: String,
        /// What failed.
        what: String,
        /// Why.
        source: libloading::Error,
    },
    /// A call returned an error status (or NULL).
    #[error("FMU {fmu}: {call} failed (status {status}){detail}")]
    Call {
        /// The FMU.
        fmu: String,
        /// The call.
        call: &'static str,
        /// Its status (or "NULL").
        status: String,
        /// What the FMU logged, if anything.
        detail: String,
    },
    /// Extracting failed.
    #[error("FMU {fmu}: cannot extract it")]
    Extract {
        /// The FMU.
        fmu: String,
        /// Why.
        source: std::io::Error,
    },
    /// The SecOC key set cannot authenticate or verify the VCU's frames.
    #[error(
        "SecOC (the host authenticates for the FMU): {0}; give a key file with every message (docs/secoc.md)"
    )]
    Secoc(#[from] evsil_dbc::secoc::SecocError),
}

/// The FMI version.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Version {
    /// FMI 2.0.
    #[serde(rename = "2.0")]
    V2,
    /// FMI 3.0.
    #[serde(rename = "3.0")]
    V3,
}

/// A variable's type, as far as the host cares.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VarKind {
    /// Real / Float64.
    Real,
    /// Integer / Int32.
    Integer,
    /// Anything else (Boolean, String, Float32, Int8, ...): not mappable.
    Other(&'static str),
}

/// One variable of the description.
#[derive(Debug, Clone)]
pub struct Variable {
    /// Name.
    pub name: String,
    /// Value reference.
    pub vr: u32,
    /// `input`, `output`, `parameter`, ...
    pub causality: String,
    /// Type.
    pub kind: VarKind,
}

/// What `modelDescription.xml` says.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Description {
    /// FMI version.
    pub version: Version,
    /// `modelName`.
    pub model_name: String,
    /// GUID (FMI 2) / instantiation token (FMI 3).
    pub token: String,
    /// `generationTool`, if given.
    pub generation_tool: Option<String>,
    /// The co-simulation `modelIdentifier`.
    pub model_identifier: String,
    /// Variables.
    #[serde(skip)]
    pub variables: Vec<Variable>,
}

impl Description {
    /// A variable by name.
    pub fn variable(&self, name: &str) -> Option<&Variable> {
        self.variables.iter().find(|v| v.name == name)
    }
}

fn kind_of(tag: &str) -> VarKind {
    match tag {
        "Real" | "Float64" => VarKind::Real,
        "Integer" | "Int32" => VarKind::Integer,
        "Boolean" => VarKind::Other("Boolean"),
        "String" => VarKind::Other("String"),
        "Enumeration" => VarKind::Other("Enumeration"),
        "Float32" => VarKind::Other("Float32"),
        "Int8" => VarKind::Other("Int8"),
        "UInt8" => VarKind::Other("UInt8"),
        "Int16" => VarKind::Other("Int16"),
        "UInt16" => VarKind::Other("UInt16"),
        "UInt32" => VarKind::Other("UInt32"),
        "Int64" => VarKind::Other("Int64"),
        "UInt64" => VarKind::Other("UInt64"),
        "Binary" => VarKind::Other("Binary"),
        "Clock" => VarKind::Other("Clock"),
        _ => VarKind::Other("unknown"),
    }
}

/// Parses a model description.
pub fn parse_description(fmu: &str, xml: &str) -> Result<Description, FmuError> {
    let bad = |why: String| FmuError::Description { fmu: fmu.to_string(), why };
    let doc = roxmltree::Document::parse(xml).map_err(|e| bad(format!("not valid XML: {e}")))?;
    let root = doc.root_element();
    if root.tag_name().name() != "fmiModelDescription" {
        return Err(bad(format!("root element is <{}>, not <fmiModelDescription>", root.tag_name().name())));
    }
    let fmi_version = root.attribute("fmiVersion").unwrap_or("");
    let version = if fmi_version.starts_with("2.") {
        Version::V2
    } else if fmi_version.starts_with("3.") {
        Version::V3
    } else {
        return Err(bad(format!("fmiVersion {fmi_version:?}: evsil-fmu-host runs FMI 2.0 and 3.0")));
    };
    let token_attr = if version == Version::V2 { "guid" } else { "instantiationToken" };
    let token = root.attribute(token_attr).ok_or_else(|| bad(format!("no {token_attr}")))?.to_string();
    let cs = root
        .children()
        .find(|n| n.has_tag_name("CoSimulation"))
        .ok_or_else(|| FmuError::NoCoSimulation { fmu: fmu.to_string() })?;
    let model_identifier = cs
        .attribute("modelIdentifier")
        .ok_or_else(|| bad("<CoSimulation> has no modelIdentifier".into()))?
        .to_string();
    let mut variables = Vec::new();
    if let Some(mv) = root.children().find(|n| n.has_tag_name("ModelVariables")) {
        for v in mv.children().filter(|n| n.is_element()) {
            // FMI 2: <ScalarVariable> with one type child; FMI 3: the type is the element.
            let (tag, node) = if v.has_tag_name("ScalarVariable") {
                match v.children().find(|c| c.is_element()) {
                    Some(c) => (c.tag_name().name().to_string(), v),
                    None => continue,
                }
            } else {
                (v.tag_name().name().to_string(), v)
            };
            let name = node.attribute("name").ok_or_else(|| bad("a variable without a name".into()))?;
            let vr = node
                .attribute("valueReference")
                .and_then(|s| s.parse::<u32>().ok())
                .ok_or_else(|| bad(format!("variable {name}: no valid valueReference")))?;
            variables.push(Variable {
                name: name.to_string(),
                vr,
                causality: node.attribute("causality").unwrap_or("local").to_string(),
                kind: kind_of(&tag),
            });
        }
    }
    Ok(Description {
        version,
        model_name: root.attribute("modelName").unwrap_or("").to_string(),
        token,
        generation_tool: root.attribute("generationTool").map(str::to_string),
        model_identifier,
        variables,
    })
}

/// The name of the call running inside the FMU now, for the crash message.
static CURRENT_CALL: AtomicPtr<c_char> = AtomicPtr::new(std::ptr::null_mut());

fn enter(label: &CStr) {
    CURRENT_CALL.store(label.as_ptr() as *mut c_char, Ordering::SeqCst);
}

fn leave() {
    CURRENT_CALL.store(std::ptr::null_mut(), Ordering::SeqCst);
}

extern "C" fn on_crash(sig: c_int) {
    let p = CURRENT_CALL.load(Ordering::SeqCst);
    // One write(2) of the whole line: a logging thread writing at the same
    // time cannot split it (a pipe write up to PIPE_BUF bytes is atomic).
    let mut buf = [0u8; 512];
    let mut len = 0;
    let mut put = |bytes: &[u8]| {
        for &b in bytes {
            if len < buf.len() - 1 {
                buf[len] = b;
                len += 1;
            }
        }
    };
    put(b"evsil-fmu-host: the FMU crashed (signal ");
    let mut num = [0u8; 4];
    let mut n = sig.unsigned_abs();
    let mut digits = 0;
    loop {
        num[3 - digits] = b'0' + (n % 10) as u8;
        n /= 10;
        digits += 1;
        if n == 0 || digits == 4 {
            break;
        }
    }
    put(&num[4 - digits..]);
    put(b") in ");
    if p.is_null() {
        put(b"evsil-fmu-host itself");
    } else {
        // SAFETY: `p` is the NUL-terminated label `enter` set; it lives while the call runs.
        put(unsafe { CStr::from_ptr(p) }.to_bytes());
    }
    put(b"\n");
    // SAFETY: write(2) and _exit(2) are async-signal-safe; the buffer is valid.
    unsafe {
        libc::write(2, buf.as_ptr().cast(), len);
        libc::_exit(3);
    }
}

/// Installs the handler that names the FMU call a crash happened in.
pub fn crash_guard() {
    for sig in [libc::SIGSEGV, libc::SIGBUS, libc::SIGFPE, libc::SIGILL, libc::SIGABRT] {
        // SAFETY: installing a handler that only calls async-signal-safe functions.
        unsafe {
            let mut sa: libc::sigaction = std::mem::zeroed();
            sa.sa_sigaction = on_crash as *const () as usize;
            sa.sa_flags = libc::SA_RESETHAND;
            libc::sigaction(sig, &sa, std::ptr::null_mut());
        }
    }
}

type Fmi2Instantiate = unsafe extern "C" fn(
    *const c_char,
    c_int,
    *const c_char,
    *const c_char,
    *const Fmi2Callbacks,
    c_int,
    c_int,
) -> *mut c_void;
type Fmi2Logger = unsafe extern "C" fn(*mut c_void, *const c_char, c_int, *const c_char, *const c_char);
type Fmi3Logger = unsafe extern "C" fn(*mut c_void, c_int, *const c_char, *const c_char);
type Fmi3Instantiate = unsafe extern "C" fn(
    *const c_char,
    *const c_char,
    *const c_char,
    bool,
    bool,
    bool,
    bool,
    *const u32,
    usize,
    *mut c_void,
    Option<Fmi3Logger>,
    *mut c_void,
) -> *mut c_void;
type Free = unsafe extern "C" fn(*mut c_void);
type Call0 = unsafe extern "C" fn(*mut c_void) -> c_int;
type Fmi2Setup = unsafe extern "C" fn(*mut c_void, c_int, f64, f64, c_int, f64) -> c_int;
type Fmi3EnterInit = unsafe extern "C" fn(*mut c_void, bool, f64, f64, bool, f64) -> c_int;
type Fmi2GetReal = unsafe extern "C" fn(*mut c_void, *const u32, usize, *mut f64) -> c_int;
type Fmi2GetInt = unsafe extern "C" fn(*mut c_void, *const u32, usize, *mut c_int) -> c_int;
type Fmi2SetReal = unsafe extern "C" fn(*mut c_void, *const u32, usize, *const f64) -> c_int;
type Fmi2SetInt = unsafe extern "C" fn(*mut c_void, *const u32, usize, *const c_int) -> c_int;
type Fmi3GetF64 = unsafe extern "C" fn(*mut c_void, *const u32, usize, *mut f64, usize) -> c_int;
type Fmi3GetI32 = unsafe extern "C" fn(*mut c_void, *const u32, usize, *mut i32, usize) -> c_int;
type Fmi3SetF64 = unsafe extern "C" fn(*mut c_void, *const u32, usize, *const f64, usize) -> c_int;
type Fmi3SetI32 = unsafe extern "C" fn(*mut c_void, *const u32, usize, *const i32, usize) -> c_int;
type Fmi2DoStep = unsafe extern "C" fn(*mut c_void, f64, f64, c_int) -> c_int;
type Fmi3DoStep =
    unsafe extern "C" fn(*mut c_void, f64, f64, bool, *mut bool, *mut bool, *mut bool, *mut f64) -> c_int;

#[repr(C)]
struct Fmi2Callbacks {
    logger: Option<Fmi2Logger>,
    allocate: Option<unsafe extern "C" fn(usize, usize) -> *mut c_void>,
    free: Option<unsafe extern "C" fn(*mut c_void)>,
    step_finished: *mut c_void,
    env: *mut c_void,
}

unsafe extern "C" fn alloc(n: usize, size: usize) -> *mut c_void {
    // SAFETY: calloc is what FMI 2 expects here.
    unsafe { libc::calloc(n, size) }
}

unsafe extern "C" fn free(p: *mut c_void) {
    // SAFETY: p came from alloc (calloc) or is NULL.
    unsafe { libc::free(p) }
}

/// What the FMU logged last (errors and warnings), for the error message.
#[derive(Debug, Default)]
struct LogSink {
    last: std::sync::Mutex<String>,
}

fn status_name(s: c_int) -> &'static str {
    match s {
        0 => "OK",
        1 => "Warning",
        2 => "Discard",
        3 => "Error",
        4 => "Fatal",
        5 => "Pending",
        _ => "invalid",
    }
}

/// Records one message. FMI 2's logger is variadic (printf-like); a stable
/// Rust function cannot read the variadic arguments, so a message that uses
/// them shows its format string (evsil's own FMUs pass none).
///
/// # Safety
/// `env` is the `LogSink` given at instantiation; strings valid or NULL.
unsafe fn record(env: *mut c_void, status: c_int, category: *const c_char, message: *const c_char) {
    let text = |p: *const c_char| {
        if p.is_null() {
            String::new()
        } else {
            // SAFETY: NUL-terminated by the FMI contract.
            unsafe { CStr::from_ptr(p) }.to_string_lossy().replace("%%", "%")
        }
    };
    let (cat, msg) = (text(category), text(message));
    match status {
        0 => tracing::debug!(category = %cat, "FMU: {msg}"),
        1 => tracing::warn!(category = %cat, "FMU: {msg}"),
        _ => tracing::error!(category = %cat, status = status_name(status), "FMU: {msg}"),
    }
    // SAFETY: env is the LogSink of the instance, alive as long as the FMU.
    if let Some(sink) = unsafe { (env as *const LogSink).as_ref() } {
        if status >= 1 {
            if let Ok(mut l) = sink.last.lock() {
                *l = msg;
            }
        }
    }
}

unsafe extern "C" fn log2(
    env: *mut c_void,
    _name: *const c_char,
    status: c_int,
    cat: *const c_char,
    msg: *const c_char,
) {
    // SAFETY: as `record`.
    let _ = std::panic::catch_unwind(|| unsafe { record(env, status, cat, msg) });
}

unsafe extern "C" fn log3(env: *mut c_void, status: c_int, cat: *const c_char, msg: *const c_char) {
    // SAFETY: as `record`.
    let _ = std::panic::catch_unwind(|| unsafe { record(env, status, cat, msg) });
}

enum Api {
    V2 {
        setup: Fmi2Setup,
        enter_init: Call0,
        exit_init: Call0,
        terminate: Call0,
        free: Free,
        get_real: Fmi2GetReal,
        get_int: Fmi2GetInt,
        set_real: Fmi2SetReal,
        set_int: Fmi2SetInt,
        do_step: Fmi2DoStep,
    },
    V3 {
        enter_init: Fmi3EnterInit,
        exit_init: Call0,
        enter_step: Call0,
        terminate: Call0,
        free: Free,
        get_f64: Fmi3GetF64,
        get_i32: Fmi3GetI32,
        set_f64: Fmi3SetF64,
        set_i32: Fmi3SetI32,
        do_step: Fmi3DoStep,
    },
}

/// An instantiated co-simulation FMU.
pub struct Fmu {
    /// What its description says.
    pub description: Description,
    /// Its file.
    pub path: PathBuf,
    label: String,
    api: Api,
    instance: *mut c_void,
    sink: Box<LogSink>,
    _callbacks: Box<Fmi2Callbacks>,
    _dir: tempfile::TempDir,
    _lib: Library,
    labels: Vec<CString>,
}

impl std::fmt::Debug for Fmu {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Fmu").field("path", &self.path).field("model", &self.description.model_name).finish()
    }
}

/// Labels for the crash message, one per call.
const CALLS: [&str; 9] = [
    "fmiInstantiate",
    "fmiEnterInitializationMode",
    "fmiExitInitializationMode",
    "fmiDoStep",
    "fmiGetReal/Float64",
    "fmiGetInteger/Int32",
    "fmiSetReal/Float64",
    "fmiSetInteger/Int32",
    "fmiTerminate",
];

impl Fmu {
    /// Unzips, checks and instantiates the FMU at `path`.
    pub fn load(path: &Path, instance_name: &str) -> Result<Self, FmuError> {
        let fmu = path.display().to_string();
        let file = std::fs::File::open(path).map_err(|source| FmuError::Read { fmu: fmu.clone(), source })?;
        let mut zip =
            zip::ZipArchive::new(file).map_err(|source| FmuError::NotZip { fmu: fmu.clone(), source })?;
        let xml = {
            let mut f = zip.by_name("modelDescription.xml").map_err(|e| FmuError::Description {
                fmu: fmu.clone(),
                why: format!("missing from the archive ({e})"),
            })?;
            let mut s = String::new();
            std::io::Read::read_to_string(&mut f, &mut s)
                .map_err(|e| FmuError::Description { fmu: fmu.clone(), why: format!("unreadable: {e}") })?;
            s
        };
        let description = parse_description(&fmu, &xml)?;
        let platform = match description.version {
            Version::V2 => "linux64",
            Version::V3 => "x86_64-linux",
        };
        let binary = format!("binaries/{platform}/{}.so", description.model_identifier);
        if zip.index_for_name(&binary).is_none() {
            let mut platforms: Vec<String> = zip
                .file_names()
                .filter_map(|n| {
                    n.strip_prefix("binaries/").and_then(|r| r.split('/').next()).map(str::to_string)
                })
                .filter(|p| !p.is_empty())
                .collect();
            platforms.sort();
            platforms.dedup();
            let present = if platforms.is_empty() {
                String::new()
            } else {
                format!("; it has {}", platforms.join(", "))
            };
            return Err(FmuError::NoBinary { fmu, expected: binary, present });
        }
        let dir = tempfile::Builder::new()
            .prefix("evsil-fmu-")
            .tempdir()
            .map_err(|source| FmuError::Extract { fmu: fmu.clone(), source })?;
        zip.extract(dir.path()).map_err(|source| FmuError::NotZip { fmu: fmu.clone(), source })?;
        let so = dir.path().join(&binary);
        // SAFETY: loading a shared library runs its initialisers: that is what
        // hosting an FMU means; the user chose this FMU.
        let lib = unsafe { Library::new(&so) }.map_err(|source| FmuError::Load {
            fmu: fmu.clone(),
            what: format!("cannot load {binary}"),
            source,
        })?;
        macro_rules! sym {
            ($name:literal) => {
                // SAFETY: the symbol has the FMI signature of its name (the FMI standard).
                *unsafe { lib.get(concat!($name, "\0").as_bytes()) }.map_err(|source| FmuError::Load {
                    fmu: fmu.clone(),
                    what: format!("{binary} lacks {}", $name),
                    source,
                })?
            };
        }
        let sink = Box::new(LogSink::default());
        let env = &*sink as *const LogSink as *mut c_void;
        let callbacks = Box::new(Fmi2Callbacks {
            logger: Some(log2),
            allocate: Some(alloc),
            free: Some(free),
            step_finished: std::ptr::null_mut(),
            env,
        });
        let labels: Vec<CString> =
            CALLS.iter().map(|c| CString::new(format!("{c} of FMU {fmu}")).unwrap_or_default()).collect();
        let name = CString::new(instance_name).unwrap_or_default();
        let token = CString::new(description.token.clone()).unwrap_or_default();
        let resources = dir.path().join("resources");
        let (api, instance) = match description.version {
            Version::V2 => {
                let instantiate: Fmi2Instantiate = sym!("fmi2Instantiate");
                let api = Api::V2 {
                    setup: sym!("fmi2SetupExperiment"),
                    enter_init: sym!("fmi2EnterInitializationMode"),
                    exit_init: sym!("fmi2ExitInitializationMode"),
                    terminate: sym!("fmi2Terminate"),
                    free: sym!("fmi2FreeInstance"),
                    get_real: sym!("fmi2GetReal"),
                    get_int: sym!("fmi2GetInteger"),
                    set_real: sym!("fmi2SetReal"),
                    set_int: sym!("fmi2SetInteger"),
                    do_step: sym!("fmi2DoStep"),
                };
                let uri = CString::new(format!("file://{}/", resources.display())).unwrap_or_default();
                enter(&labels[0]);
                // SAFETY: FMI 2.0 fmi2Instantiate; every pointer is valid through the call,
                // the callbacks and the sink live as long as the instance.
                let inst =
                    unsafe { instantiate(name.as_ptr(), 1, token.as_ptr(), uri.as_ptr(), &*callbacks, 0, 0) };
                leave();
                (api, inst)
            }
            Version::V3 => {
                let instantiate: Fmi3Instantiate = sym!("fmi3InstantiateCoSimulation");
                let api = Api::V3 {
                    enter_init: sym!("fmi3EnterInitializationMode"),
                    exit_init: sym!("fmi3ExitInitializationMode"),
                    enter_step: sym!("fmi3EnterStepMode"),
                    terminate: sym!("fmi3Terminate"),
                    free: sym!("fmi3FreeInstance"),
                    get_f64: sym!("fmi3GetFloat64"),
                    get_i32: sym!("fmi3GetInt32"),
                    set_f64: sym!("fmi3SetFloat64"),
                    set_i32: sym!("fmi3SetInt32"),
                    do_step: sym!("fmi3DoStep"),
                };
                let rp = CString::new(format!("{}/", resources.display())).unwrap_or_default();
                enter(&labels[0]);
                // SAFETY: FMI 3.0 fmi3InstantiateCoSimulation; pointers valid as above.
                let inst = unsafe {
                    instantiate(
                        name.as_ptr(),
                        token.as_ptr(),
                        rp.as_ptr(),
                        false,
                        false,
                        false,
                        false,
                        std::ptr::null(),
                        0,
                        env,
                        Some(log3),
                        std::ptr::null_mut(),
                    )
                };
                leave();
                (api, inst)
            }
        };
        let label = format!("{} ({fmu})", description.model_name);
        if instance.is_null() {
            let detail = sink.last.lock().map(|l| l.clone()).unwrap_or_default();
            return Err(FmuError::Call {
                fmu,
                call: "instantiate",
                status: "NULL".into(),
                detail: if detail.is_empty() { String::new() } else { format!(": {detail}") },
            });
        }
        Ok(Self {
            description,
            path: path.to_path_buf(),
            label,
            api,
            instance,
            sink,
            _callbacks: callbacks,
            _dir: dir,
            _lib: lib,
            labels,
        })
    }

    /// "model name (path)".
    pub fn label(&self) -> &str {
        &self.label
    }

    fn check(&self, call: &'static str, status: c_int) -> Result<(), FmuError> {
        if status <= 1 {
            return Ok(());
        }
        let detail = self.sink.last.lock().map(|l| l.clone()).unwrap_or_default();
        Err(FmuError::Call {
            fmu: self.path.display().to_string(),
            call,
            status: status_name(status).into(),
            detail: if detail.is_empty() { String::new() } else { format!(": {detail}") },
        })
    }

    /// Enters initialisation mode (start time 0).
    pub fn enter_initialisation(&mut self) -> Result<(), FmuError> {
        enter(&self.labels[1]);
        // SAFETY: a live instance of this API.
        let s = unsafe {
            match &self.api {
                Api::V2 { setup, enter_init, .. } => {
                    let s = setup(self.instance, 0, 0.0, 0.0, 0, 0.0);
                    if s > 1 {
                        s
                    } else {
                        enter_init(self.instance)
                    }
                }
                Api::V3 { enter_init, .. } => enter_init(self.instance, false, 0.0, 0.0, false, 0.0),
            }
        };
        leave();
        self.check("enterInitializationMode", s)
    }

    /// Leaves initialisation mode (FMI 3: and enters step mode).
    pub fn exit_initialisation(&mut self) -> Result<(), FmuError> {
        enter(&self.labels[2]);
        // SAFETY: a live instance of this API.
        let s = unsafe {
            match &self.api {
                Api::V2 { exit_init, .. } => exit_init(self.instance),
                Api::V3 { exit_init, enter_step, .. } => {
                    let s = exit_init(self.instance);
                    if s > 1 {
                        s
                    } else {
                        enter_step(self.instance)
                    }
                }
            }
        };
        leave();
        self.check("exitInitializationMode", s)
    }

    /// One communication step.
    pub fn do_step(&mut self, t: f64, h: f64) -> Result<(), FmuError> {
        enter(&self.labels[3]);
        let (mut a, mut b, mut c, mut last) = (false, false, false, 0.0);
        // SAFETY: a live instance; the out-pointers are valid locals.
        let s = unsafe {
            match &self.api {
                Api::V2 { do_step, .. } => do_step(self.instance, t, h, 1),
                Api::V3 { do_step, .. } => {
                    do_step(self.instance, t, h, true, &mut a, &mut b, &mut c, &mut last)
                }
            }
        };
        leave();
        self.check("doStep", s)
    }

    /// Reads Real/Float64 variables.
    pub fn get_real(&mut self, vrs: &[u32], out: &mut [f64]) -> Result<(), FmuError> {
        if vrs.is_empty() {
            return Ok(());
        }
        enter(&self.labels[4]);
        let n = vrs.len().min(out.len());
        // SAFETY: arrays of n elements.
        let s = unsafe {
            match &self.api {
                Api::V2 { get_real, .. } => get_real(self.instance, vrs.as_ptr(), n, out.as_mut_ptr()),
                Api::V3 { get_f64, .. } => get_f64(self.instance, vrs.as_ptr(), n, out.as_mut_ptr(), n),
            }
        };
        leave();
        self.check("getReal/getFloat64", s)
    }

    /// Reads Integer/Int32 variables.
    pub fn get_int(&mut self, vrs: &[u32], out: &mut [i32]) -> Result<(), FmuError> {
        if vrs.is_empty() {
            return Ok(());
        }
        enter(&self.labels[5]);
        let n = vrs.len().min(out.len());
        // SAFETY: arrays of n elements.
        let s = unsafe {
            match &self.api {
                Api::V2 { get_int, .. } => get_int(self.instance, vrs.as_ptr(), n, out.as_mut_ptr()),
                Api::V3 { get_i32, .. } => get_i32(self.instance, vrs.as_ptr(), n, out.as_mut_ptr(), n),
            }
        };
        leave();
        self.check("getInteger/getInt32", s)
    }

    /// Writes Real/Float64 variables.
    pub fn set_real(&mut self, vrs: &[u32], vals: &[f64]) -> Result<(), FmuError> {
        if vrs.is_empty() {
            return Ok(());
        }
        enter(&self.labels[6]);
        let n = vrs.len().min(vals.len());
        // SAFETY: arrays of n elements.
        let s = unsafe {
            match &self.api {
                Api::V2 { set_real, .. } => set_real(self.instance, vrs.as_ptr(), n, vals.as_ptr()),
                Api::V3 { set_f64, .. } => set_f64(self.instance, vrs.as_ptr(), n, vals.as_ptr(), n),
            }
        };
        leave();
        self.check("setReal/setFloat64", s)
    }

    /// Writes Integer/Int32 variables.
    pub fn set_int(&mut self, vrs: &[u32], vals: &[i32]) -> Result<(), FmuError> {
        if vrs.is_empty() {
            return Ok(());
        }
        enter(&self.labels[7]);
        let n = vrs.len().min(vals.len());
        // SAFETY: arrays of n elements.
        let s = unsafe {
            match &self.api {
                Api::V2 { set_int, .. } => set_int(self.instance, vrs.as_ptr(), n, vals.as_ptr()),
                Api::V3 { set_i32, .. } => set_i32(self.instance, vrs.as_ptr(), n, vals.as_ptr(), n),
            }
        };
        leave();
        self.check("setInteger/setInt32", s)
    }
}

impl Drop for Fmu {
    fn drop(&mut self) {
        enter(&self.labels[8]);
        // SAFETY: a live instance, terminated and freed once.
        unsafe {
            match &self.api {
                Api::V2 { terminate, free, .. } | Api::V3 { terminate, free, .. } => {
                    terminate(self.instance);
                    free(self.instance);
                }
            }
        }
        leave();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn descriptions_of_both_versions_parse() -> Result<(), FmuError> {
        let v2 = r#"<fmiModelDescription fmiVersion="2.0" modelName="m" guid="{g}"><CoSimulation modelIdentifier="m"/>
          <ModelVariables><ScalarVariable name="x" valueReference="3" causality="input"><Real start="0"/></ScalarVariable>
          <ScalarVariable name="b" valueReference="4" causality="output"><Boolean/></ScalarVariable></ModelVariables></fmiModelDescription>"#;
        let d = parse_description("t", v2)?;
        assert_eq!((d.version, d.token.as_str(), d.variables.len()), (Version::V2, "{g}", 2));
        assert_eq!(d.variables[0].kind, VarKind::Real);
        assert_eq!(d.variables[1].kind, VarKind::Other("Boolean"));
        let v3 = r#"<fmiModelDescription fmiVersion="3.0" modelName="m" instantiationToken="t"><CoSimulation modelIdentifier="m"/>
          <ModelVariables><Int32 name="i" valueReference="1" causality="output"/></ModelVariables></fmiModelDescription>"#;
        let d = parse_description("t", v3)?;
        assert_eq!((d.version, d.variables[0].kind), (Version::V3, VarKind::Integer));
        let me = r#"<fmiModelDescription fmiVersion="2.0" modelName="m" guid="g"><ModelExchange modelIdentifier="m"/></fmiModelDescription>"#;
        assert!(matches!(parse_description("t", me), Err(FmuError::NoCoSimulation { .. })));
        Ok(())
    }
}
