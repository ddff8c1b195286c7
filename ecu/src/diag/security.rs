//! SecurityAccess (0x27) level 1: seed and key, attempt counter, delay.
//!
//! The algorithm (a bench's, documented so a tester can implement it; it
//! protects calibration from an accidental write, not from an attacker):
//!
//! ```text
//! key = rotate_left(seed XOR 0x4556534C, 5) + 0x20171125   (u32, wrapping, big-endian on the wire)
//! ```
//!
//! Seeds are 4 bytes, never 0 (0 means "already unlocked"), from a xorshift
//! generator mixed with the request time (time passed in: a lockstep run
//! stays a pure function of its scenario). Three wrong keys in a row give
//! NRC 0x36 and lock requestSeed out for [`LOCKOUT`] (NRC 0x37). Seeds and
//! keys are never logged.

use std::time::Duration;

/// Wrong keys in a row before the lockout.
pub const MAX_ATTEMPTS: u8 = 3;
/// How long requestSeed is refused after [`MAX_ATTEMPTS`] wrong keys.
pub const LOCKOUT: Duration = Duration::from_secs(10);

const KEY_XOR: u32 = 0x4556_534C;
const KEY_ADD: u32 = 0x2017_1125;

/// The key for a seed.
pub fn key_for(seed: u32) -> u32 {
    (seed ^ KEY_XOR).rotate_left(5).wrapping_add(KEY_ADD)
}

/// Outcome of a requestSeed or sendKey.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SecurityError {
    /// sendKey without a seed.
    Sequence,
    /// Wrong key, attempts left.
    InvalidKey,
    /// Wrong key, the last attempt: locked out now.
    Exceeded,
    /// Still locked out.
    Delay,
}

/// Security level 1's state.
#[derive(Debug, Clone)]
pub struct Security {
    unlocked: bool,
    seed: Option<u32>,
    failed: u8,
    locked_until: Option<Duration>,
    rng: u32,
}

impl Default for Security {
    fn default() -> Self {
        Self { unlocked: false, seed: None, failed: 0, locked_until: None, rng: 0x2545_F491 }
    }
}

impl Security {
    /// True once a correct key was sent (until the session changes).
    pub fn unlocked(&self) -> bool {
        self.unlocked
    }

    /// Locks again (a session change, a reset); the attempt counter and a
    /// running delay stay.
    pub fn lock(&mut self) {
        self.unlocked = false;
        self.seed = None;
    }

    /// requestSeed at `now`: the seed (0 when already unlocked).
    pub fn request_seed(&mut self, now: Duration) -> Result<u32, SecurityError> {
        if self.locked_until.is_some_and(|t| now < t) {
            return Err(SecurityError::Delay);
        }
        self.locked_until = None;
        if self.unlocked {
            return Ok(0);
        }
        // xorshift32, mixed with the time in ms.
        let mut x = self.rng ^ (now.as_millis() as u32).wrapping_mul(0x9E37_79B9);
        x ^= x << 13;
        x ^= x >> 17;
        x ^= x << 5;
        if x == 0 {
            x = 0x1234_5678;
        }
        self.rng = x;
        self.seed = Some(x);
        Ok(x)
    }

    /// sendKey at `now`. The seed is used up either way.
    pub fn send_key(&mut self, now: Duration, key: u32) -> Result<(), SecurityError> {
        let Some(seed) = self.seed.take() else { return Err(SecurityError::Sequence) };
        if key == key_for(seed) {
            self.unlocked = true;
            self.failed = 0;
            return Ok(());
        }
        self.failed = self.failed.saturating_add(1);
        if self.failed >= MAX_ATTEMPTS {
            self.failed = 0;
            self.locked_until = Some(now + LOCKOUT);
            return Err(SecurityError::Exceeded);
        }
        Err(SecurityError::InvalidKey)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_right_key_unlocks_and_three_wrong_ones_lock_out() {
        let mut s = Security::default();
        let t = Duration::from_secs(1);
        assert_eq!(s.send_key(t, 1), Err(SecurityError::Sequence));
        for expected in [SecurityError::InvalidKey, SecurityError::InvalidKey, SecurityError::Exceeded] {
            let seed = s.request_seed(t).expect("seed");
            assert_ne!(seed, 0);
            assert_eq!(s.send_key(t, key_for(seed) ^ 1), Err(expected));
        }
        assert_eq!(s.request_seed(t + LOCKOUT - Duration::from_millis(10)), Err(SecurityError::Delay));
        let seed = s.request_seed(t + LOCKOUT).expect("after the delay");
        assert_eq!(s.send_key(t + LOCKOUT, key_for(seed)), Ok(()));
        assert!(s.unlocked());
        assert_eq!(s.request_seed(t + LOCKOUT), Ok(0));
    }
}
