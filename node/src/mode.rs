//! How a run is clocked and connected: the one definition, used by the node
//! processes' options, their exit reports and the run's summary.

/// How time advances and where the nodes run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Two processes, virtual time: a tick runs as soon as the peer has answered the previous one.
    Lockstep,
    /// Two processes on the wall clock: a tick every 10 ms.
    Realtime,
    /// Both nodes in one process on an in-memory bus, virtual time.
    Mem,
}

impl Mode {
    /// The name used on the command line and in the reports.
    pub fn name(self) -> &'static str {
        match self {
            Self::Lockstep => "lockstep",
            Self::Realtime => "realtime",
            Self::Mem => "mem",
        }
    }
}

impl std::fmt::Display for Mode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A mode name that is none of `lockstep`, `realtime`, `mem`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown mode '{0}' (lockstep, realtime, mem)")]
pub struct UnknownMode(pub String);

impl std::str::FromStr for Mode {
    type Err = UnknownMode;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "lockstep" => Ok(Self::Lockstep),
            "realtime" => Ok(Self::Realtime),
            "mem" => Ok(Self::Mem),
            other => Err(UnknownMode(other.to_string())),
        }
    }
}
