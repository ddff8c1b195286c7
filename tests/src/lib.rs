//! Helpers shared by the integration tests in `tests/tests/` (the tests
//! themselves live there; this crate has no other library code).

use std::path::{Path, PathBuf};

/// The `evsil` binary: `$EVSIL_BIN`, else the one in the test's target folder
/// (with `evsil-plant` and `evsil-ecu` beside it).
pub fn evsil() -> Result<PathBuf, String> {
    if let Some(p) = std::env::var_os("EVSIL_BIN") {
        return Ok(PathBuf::from(p));
    }
    // target/<profile>/deps/<test>-<hash> -> target/<profile>/evsil
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let dir = exe.parent().and_then(Path::parent).ok_or("no target folder above the test binary")?;
    for name in ["evsil", "evsil-plant", "evsil-ecu"] {
        if !dir.join(name).is_file() {
            return Err(format!(
                "{} not found: build the workspace first (cargo build --release) or set EVSIL_BIN",
                dir.join(name).display()
            ));
        }
    }
    Ok(dir.join("evsil"))
}

/// A UDP bus URL of this test's own (239.74.164.x; the default bus is
/// 239.74.163.2:43113), so that concurrent runs on the machine do not cross.
/// `salt` tells apart several buses of one test process.
pub fn udp_bus_for_test(salt: &str) -> String {
    let pid = std::process::id();
    let s = u32::from(fnv1a::hash(salt.as_bytes()) as u16);
    format!("udp:239.74.164.{}:{}", 1 + (pid + s) % 250, 44_000 + (pid * 7 + s) % 20_000)
}

/// True for a candump `ID#DATA` field of the lockstep protocol's start-up
/// announcements (`SIL_TickAck` with the HELLO index) and the recorder's flow
/// control (`SIL_RecorderAck`): their number depends on process timing.
pub fn is_startup_or_flow_control(frame: &str) -> bool {
    frame.starts_with("701#FFFFFFFF") || frame.starts_with("702#")
}

/// FNV-1a, 64 bit: a stable hash for comparing large outputs without storing them.
pub mod fnv1a {
    const OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
    const PRIME: u64 = 0x0000_0100_0000_01b3;

    /// An incremental hasher.
    #[derive(Debug, Clone, Copy)]
    pub struct Hasher(u64);

    impl Default for Hasher {
        fn default() -> Self {
            Self::new()
        }
    }

    impl Hasher {
        /// A hasher with nothing written.
        pub fn new() -> Self {
            Self(OFFSET)
        }
        /// Adds bytes.
        pub fn write(&mut self, bytes: &[u8]) {
            for b in bytes {
                self.0 = (self.0 ^ u64::from(*b)).wrapping_mul(PRIME);
            }
        }
        /// The hash so far.
        pub fn finish(&self) -> u64 {
            self.0
        }
        /// The hash so far, as 16 hex digits.
        pub fn hex(&self) -> String {
            format!("{:016x}", self.0)
        }
    }

    /// The hash of `bytes`.
    pub fn hash(bytes: &[u8]) -> u64 {
        let mut h = Hasher::new();
        h.write(bytes);
        h.finish()
    }

    /// The hash of `bytes`, as 16 hex digits.
    pub fn hash_hex(bytes: &[u8]) -> String {
        format!("{:016x}", hash(bytes))
    }
}
