//! Which program plays a side of the bench: `evsil run --vcu ...` and
//! `--plant ...` (also the harness's `vcu=` / `plant=`).
//!
//! | written | meaning |
//! |---|---|
//! | `builtin` (default) | evsil's own `evsil-ecu` / `evsil-plant` |
//! | `external` | a node already on the bus (or started by hand): nothing is launched, the run waits for it |
//! | `fmu:PATH[,map=FILE]` | `evsil-fmu-host --side SIDE --fmu PATH [--map FILE]` and the usual node arguments |
//! | anything else | a command line, split like a POSIX shell would (quotes, backslashes; no expansion) |
//!
//! A command gets the run in environment variables ([`ENV_VARS`]) and the
//! usual node arguments (`--scenario FILE --bus URL --session HEX --mode MODE
//! --report FILE`), which it may ignore: they are appended to its words, or,
//! when one word is exactly [`ARGS_MARKER`] (`{}`), put in its place.

use std::path::PathBuf;

/// The word a command line may contain to say where the node arguments go.
pub const ARGS_MARKER: &str = "{}";

/// The environment a launched program gets (name, meaning), documented in
/// docs/byoc.md; set for every launched node, built in or not.
pub const ENV_VARS: &[(&str, &str)] = &[
    ("EVSIL_SIDE", "vcu or plant: the side this program plays"),
    ("EVSIL_BUS", "the bus URL (socketcan:IFACE, udp:GROUP:PORT)"),
    ("EVSIL_MODE", "lockstep or realtime"),
    ("EVSIL_TICK_MS", "the tick, ms (10)"),
    ("EVSIL_SESSION", "the run's protocol session, 4 hex digits"),
    ("EVSIL_SCENARIO", "the resolved scenario file (TOML) in the run directory"),
    ("EVSIL_CYCLE", "the drive cycle as CSV (time_s,speed_kmh) in the run directory"),
    ("EVSIL_DURATION_S", "the scenario's length, s"),
    ("EVSIL_RUN_DIR", "the run directory"),
    ("EVSIL_REPORT", "where the program may write its exit report (JSON, optional)"),
    ("EVSIL_SECOC_KEYS", "the run's SecOC key file, when it has one (unset: the insecure default keys)"),
];

/// The program playing one side.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum NodeChoice {
    /// evsil's own node process.
    #[default]
    Builtin,
    /// A command line (program and arguments), already split.
    Command(Vec<String>),
    /// Nothing launched: a node already on the bus.
    External,
    /// A Functional Mock-up Unit run by `evsil-fmu-host`.
    Fmu {
        /// The `.fmu` file.
        path: PathBuf,
        /// The signal map (`--map FILE`), if any.
        map: Option<PathBuf>,
    },
}

/// Why a `--vcu` / `--plant` value is not a node choice.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ChoiceError {
    /// Nothing, or only blanks.
    #[error("empty: give builtin, external, fmu:PATH[,map=FILE] or a command line")]
    Empty,
    /// Quotes that do not close, a trailing backslash.
    #[error("cannot split the command line `{line}` like a shell: {reason}")]
    Split {
        /// The command line as given.
        line: String,
        /// What the splitter said.
        reason: String,
    },
    /// `fmu:` without a path.
    #[error("`{0}`: fmu: needs the path of the .fmu file, as fmu:PATH[,map=FILE]")]
    FmuPath(String),
    /// An option after the FMU's path that is not `map=FILE`.
    #[error("`{given}`: unknown FMU option `{option}`; the only one is map=FILE")]
    FmuOption {
        /// The whole value.
        given: String,
        /// The option.
        option: String,
    },
}

impl std::str::FromStr for NodeChoice {
    type Err = ChoiceError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let t = s.trim();
        match t {
            "" => return Err(ChoiceError::Empty),
            "builtin" => return Ok(Self::Builtin),
            "external" => return Ok(Self::External),
            _ => {}
        }
        if let Some(rest) = t.strip_prefix("fmu:") {
            let mut parts = rest.split(',');
            let path = parts.next().unwrap_or_default().trim();
            if path.is_empty() {
                return Err(ChoiceError::FmuPath(s.into()));
            }
            let mut map = None;
            for opt in parts {
                match opt.trim().strip_prefix("map=") {
                    Some(m) if !m.is_empty() => map = Some(PathBuf::from(m)),
                    _ => return Err(ChoiceError::FmuOption { given: s.into(), option: opt.into() }),
                }
            }
            return Ok(Self::Fmu { path: PathBuf::from(path), map });
        }
        let words = shell_words::split(t)
            .map_err(|e| ChoiceError::Split { line: s.into(), reason: e.to_string() })?;
        if words.is_empty() {
            return Err(ChoiceError::Empty);
        }
        Ok(Self::Command(words))
    }
}

impl std::fmt::Display for NodeChoice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Builtin => f.write_str("builtin"),
            Self::External => f.write_str("external"),
            Self::Fmu { path, map: None } => write!(f, "fmu:{}", path.display()),
            Self::Fmu { path, map: Some(m) } => write!(f, "fmu:{},map={}", path.display(), m.display()),
            Self::Command(w) => f.write_str(&shell_words::join(w)),
        }
    }
}

impl NodeChoice {
    /// True for evsil's own node process.
    pub fn is_builtin(&self) -> bool {
        matches!(self, Self::Builtin)
    }

    /// True when a process of the bench's own shells plays the side (the
    /// built-in node or the FMU host): it takes every node argument,
    /// including the real-time start handshake and the recorder window.
    pub fn speaks_shell_args(&self) -> bool {
        matches!(self, Self::Builtin | Self::Fmu { .. })
    }
}

/// Where `node_args` go in a command's words: in place of the word
/// [`ARGS_MARKER`] if there is one (every such word), else at the end.
pub fn command_line(words: &[String], node_args: &[String]) -> Vec<String> {
    if words.iter().any(|w| w == ARGS_MARKER) {
        let mut out = Vec::with_capacity(words.len() + node_args.len());
        for w in words {
            if w == ARGS_MARKER {
                out.extend(node_args.iter().cloned());
            } else {
                out.push(w.clone());
            }
        }
        out
    } else {
        words.iter().chain(node_args).cloned().collect()
    }
}

/// The two sides' programs of one run, and how long to wait for one that is
/// not evsil's own to appear on the bus.
#[derive(Debug, Clone)]
pub struct Nodes {
    /// The VCU.
    pub vcu: NodeChoice,
    /// The plant.
    pub plant: NodeChoice,
    /// How long a program or an external node may take to appear on the bus.
    pub appear_timeout: std::time::Duration,
}

/// How long, by default, a node that is not evsil's own may take to appear
/// on the bus (a Python program importing cantools takes about a second).
pub const APPEAR_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(10);

impl Default for Nodes {
    fn default() -> Self {
        Self { vcu: NodeChoice::Builtin, plant: NodeChoice::Builtin, appear_timeout: APPEAR_TIMEOUT }
    }
}

impl Nodes {
    /// Both sides evsil's own.
    pub fn all_builtin(&self) -> bool {
        self.vcu.is_builtin() && self.plant.is_builtin()
    }

    /// Both sides on evsil's own transport (`evsil-bus`): evsil's nodes, or
    /// an FMU in `evsil-fmu-host`. A command or an external node may be any
    /// program (python-can, the C client) and read one frame per datagram.
    pub fn all_speak_evsil_bus(&self) -> bool {
        let ours = |c: &NodeChoice| matches!(c, NodeChoice::Builtin | NodeChoice::Fmu { .. });
        ours(&self.vcu) && ours(&self.plant)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(s: &str) -> Result<NodeChoice, ChoiceError> {
        s.parse()
    }

    fn words(w: &[&str]) -> NodeChoice {
        NodeChoice::Command(w.iter().map(|s| s.to_string()).collect())
    }

    #[test]
    fn keywords() {
        assert_eq!(p("builtin"), Ok(NodeChoice::Builtin));
        assert_eq!(p(" external "), Ok(NodeChoice::External));
        assert_eq!(p(""), Err(ChoiceError::Empty));
        assert_eq!(p("   "), Err(ChoiceError::Empty));
    }

    #[test]
    fn commands_split_like_a_shell() {
        assert_eq!(p("examples/vcu-c/vcu"), Ok(words(&["examples/vcu-c/vcu"])));
        assert_eq!(
            p(".venv/bin/python examples/vcu-python/vcu.py --kp 2"),
            Ok(words(&[".venv/bin/python", "examples/vcu-python/vcu.py", "--kp", "2"]))
        );
        assert_eq!(
            p(r#"sh -c 'exec my vcu' "a b" c\ d"#),
            Ok(words(&["sh", "-c", "exec my vcu", "a b", "c d"]))
        );
        // No expansion: a shell would, a launcher must not.
        assert_eq!(p("vcu $HOME *"), Ok(words(&["vcu", "$HOME", "*"])));
        assert!(matches!(p("vcu 'unclosed"), Err(ChoiceError::Split { .. })));
        // "builtin" as a word among others is a program's argument, not the keyword.
        assert_eq!(p("./vcu builtin"), Ok(words(&["./vcu", "builtin"])));
    }

    #[test]
    fn fmus() {
        assert_eq!(p("fmu:ctl.fmu"), Ok(NodeChoice::Fmu { path: "ctl.fmu".into(), map: None }));
        assert_eq!(
            p("fmu:m/ctl.fmu,map=m/map.toml"),
            Ok(NodeChoice::Fmu { path: "m/ctl.fmu".into(), map: Some("m/map.toml".into()) })
        );
        assert!(matches!(p("fmu:"), Err(ChoiceError::FmuPath(_))));
        assert!(matches!(p("fmu:ctl.fmu,step=1"), Err(ChoiceError::FmuOption { .. })));
        assert!(matches!(p("fmu:ctl.fmu,map="), Err(ChoiceError::FmuOption { .. })));
    }

    #[test]
    fn display_round_trips() {
        for s in ["builtin", "external", "fmu:a.fmu", "fmu:a.fmu,map=b.toml", "./vcu --kp 2", "sh -c 'a b'"] {
            let c = p(s).expect(s);
            assert_eq!(p(&c.to_string()), Ok(c), "{s}");
        }
    }

    #[test]
    fn node_arguments_appended_or_at_the_marker() {
        let args: Vec<String> = vec!["--bus".into(), "udp".into()];
        let w = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        assert_eq!(command_line(&w(&["vcu", "-v"]), &args), w(&["vcu", "-v", "--bus", "udp"]));
        assert_eq!(command_line(&w(&["vcu", "{}", "-v"]), &args), w(&["vcu", "--bus", "udp", "-v"]));
        // The marker inside a word is not the marker.
        assert_eq!(command_line(&w(&["vcu", "x{}"]), &args), w(&["vcu", "x{}", "--bus", "udp"]));
    }
}
