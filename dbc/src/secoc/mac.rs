//! The MAC: AES-128-CMAC (RFC 4493, NIST SP 800-38B) over the data to
//! authenticate, truncated to its first [`MAC_BYTES`] bytes (the most
//! significant 24 bits), as the AUTOSAR SecOC profiles truncate it.
//!
//! The data to authenticate is `DataID (16 bit, big-endian) || the authentic
//! payload bytes || the full 64-bit freshness value (big-endian)`; at most
//! 2 + 7 + 8 = 17 bytes for a classic CAN frame, built on the stack.

use super::keys::Key;
use aes::cipher::{BlockEncrypt, KeyInit};
use aes::{Aes128, Block};

/// Bytes of the truncated MAC carried on the bus (24 bits).
pub const MAC_BYTES: usize = 3;

/// The largest data to authenticate: data ID, 8 payload bytes, freshness.
const MAX_DATA: usize = 2 + 8 + 8;

/// A key ready for use: the AES-128 key schedule (RustCrypto `aes`) and the
/// CMAC subkeys K1, K2 computed once, so a frame's MAC costs its two AES
/// blocks and nothing else.
///
/// Why not the `cmac` crate's `Cmac` on the hot path: it derives the
/// subkeys again in every `finalize` (one more AES block) and, being
/// stateful, has to be cloned per frame (a 752-byte copy); together 136 ns
/// against 11 ns for the two blocks, six times per tick. The mode below is
/// RFC 4493 section 2.4 as written; the `cmac` crate stays the reference
/// it is tested against (`same_as_the_cmac_crate`, any key, 0-64 bytes),
/// with the RFC's vectors and Python `cryptography` (tests/python/test_secoc.py).
#[derive(Clone)]
pub struct MacKey {
    cipher: Aes128,
    k1: [u8; 16],
    k2: [u8; 16],
}

impl core::fmt::Debug for MacKey {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("MacKey(<redacted>)")
    }
}

/// Doubling in GF(2^128) (RFC 4493 2.3): shift left one bit, and xor the
/// constant R_128 = 0x87 when the bit shifted out was set.
fn dbl(b: [u8; 16]) -> [u8; 16] {
    let v = u128::from_be_bytes(b);
    let r = if v >> 127 == 1 { 0x87 } else { 0 };
    ((v << 1) ^ r).to_be_bytes()
}

impl MacKey {
    /// The key schedule and subkeys of this key (RFC 4493 2.3: L = AES(K, 0),
    /// K1 = dbl(L), K2 = dbl(K1)).
    pub fn new(key: &Key) -> Self {
        let cipher = Aes128::new(key.bytes().into());
        let mut l = Block::default();
        cipher.encrypt_block(&mut l);
        let k1 = dbl(l.into());
        Self { cipher, k1, k2: dbl(k1) }
    }

    /// The full 16-byte AES-128-CMAC of `data` (RFC 4493 2.4): CBC-MAC over
    /// the blocks, the last one xored with K1 when complete, else padded
    /// with 0x80 0x00... and xored with K2.
    pub fn cmac(&self, data: &[u8]) -> [u8; 16] {
        let blocks = data.len().div_ceil(16).max(1);
        let (head, last) = data.split_at((blocks - 1) * 16);
        // The chaining value as one 128-bit word: a block's xor is one
        // instruction pair, not sixteen byte operations (a frame's MAC is
        // two blocks; counted by callgrind, the byte loops took more
        // instructions than the AES-NI rounds).
        let mut x = 0u128;
        for chunk in head.chunks_exact(16) {
            let mut b = [0u8; 16];
            b.copy_from_slice(chunk);
            x = self.encrypt(x ^ u128::from_ne_bytes(b));
        }
        let mut m = [0u8; 16];
        m[..last.len()].copy_from_slice(last);
        let sub = if last.len() == 16 {
            self.k1
        } else {
            m[last.len()] = 0x80;
            self.k2
        };
        self.encrypt(x ^ u128::from_ne_bytes(m) ^ u128::from_ne_bytes(sub)).to_ne_bytes()
    }

    /// One AES block of the bytes `block` holds (native order in, native order out).
    fn encrypt(&self, block: u128) -> u128 {
        let mut b = Block::from(block.to_ne_bytes());
        self.cipher.encrypt_block(&mut b);
        u128::from_ne_bytes(b.into())
    }

    /// The truncated MAC of one authentic payload under `freshness`.
    ///
    /// `data_id` is the authentic message's CAN ID, `authentic` the payload
    /// bytes covered (for the VCU commands bytes 1..3, for `VCU_Status` 1..7).
    pub fn truncated(&self, data_id: u16, authentic: &[u8], freshness: u64) -> [u8; MAC_BYTES] {
        let mut buf = [0u8; MAX_DATA];
        let n = data_to_authenticate(&mut buf, data_id, authentic, freshness);
        let full = self.cmac(&buf[..n]);
        [full[0], full[1], full[2]]
    }
}

/// Writes `DataID || authentic || freshness` into `buf`; the length written.
/// `authentic` longer than 8 bytes is cut to 8 (no classic CAN payload is).
pub fn data_to_authenticate(
    buf: &mut [u8; MAX_DATA],
    data_id: u16,
    authentic: &[u8],
    freshness: u64,
) -> usize {
    let a = &authentic[..authentic.len().min(8)];
    buf[..2].copy_from_slice(&data_id.to_be_bytes());
    buf[2..2 + a.len()].copy_from_slice(a);
    let end = 2 + a.len() + 8;
    buf[2 + a.len()..end].copy_from_slice(&freshness.to_be_bytes());
    end
}

/// Compares two MACs without an early exit on the first differing byte.
pub fn mac_eq(a: &[u8; MAC_BYTES], b: &[u8; MAC_BYTES]) -> bool {
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hex(s: &str) -> Vec<u8> {
        (0..s.len()).step_by(2).filter_map(|i| u8::from_str_radix(&s[i..i + 2], 16).ok()).collect()
    }

    fn rfc_key() -> MacKey {
        let mut k = [0u8; 16];
        k.copy_from_slice(&hex("2b7e151628aed2a6abf7158809cf4f3c"));
        MacKey::new(&Key::from_bytes(k))
    }

    const MSG: &str = "6bc1bee22e409f96e93d7e117393172aae2d8a571e03ac9c9eb76fac45af8e5130c81c46a35ce411e5fbc1191a0a52eff69f2445df4f9b17ad2b417be66c3710";

    // RFC 4493 section 4, examples 1 to 4.
    #[test]
    fn rfc4493_vectors() {
        let k = rfc_key();
        let m = hex(MSG);
        assert_eq!(k.cmac(&[]).to_vec(), hex("bb1d6929e95937287fa37d129b756746"));
        assert_eq!(k.cmac(&m[..16]).to_vec(), hex("070a16b46b4d4144f79bdd9dd04a287c"));
        assert_eq!(k.cmac(&m[..40]).to_vec(), hex("dfa66747de9ae63030ca32611497c827"));
        assert_eq!(k.cmac(&m[..64]).to_vec(), hex("51f0bebf7e3b9d92fc49741779363cfe"));
    }

    proptest::proptest! {
        // The mode above against the RustCrypto `cmac` crate, the reference.
        #[test]
        fn same_as_the_cmac_crate(key: [u8; 16], data in proptest::collection::vec(proptest::num::u8::ANY, 0..=64)) {
            use cmac::{Cmac, Mac};
            let mut reference = <Cmac<Aes128> as cmac::digest::KeyInit>::new(&key.into());
            reference.update(&data);
            let expected: [u8; 16] = reference.finalize().into_bytes().into();
            proptest::prop_assert_eq!(MacKey::new(&Key::from_bytes(key)).cmac(&data), expected);
        }
    }

    #[test]
    fn data_to_authenticate_layout() {
        let mut buf = [0u8; MAX_DATA];
        let n = data_to_authenticate(&mut buf, 0x00A0, &[0x15, 0x7B, 0x00], 0x0102);
        assert_eq!(&buf[..n], &[0x00, 0xA0, 0x15, 0x7B, 0x00, 0, 0, 0, 0, 0, 0, 0x01, 0x02]);
    }

    #[test]
    fn truncation_is_the_first_three_bytes() {
        let k = rfc_key();
        let mut buf = [0u8; MAX_DATA];
        let n = data_to_authenticate(&mut buf, 0x00A1, &[1, 2, 3], 7);
        let full = k.cmac(&buf[..n]);
        assert_eq!(k.truncated(0x00A1, &[1, 2, 3], 7), [full[0], full[1], full[2]]);
        assert!(mac_eq(&[1, 2, 3], &[1, 2, 3]));
        assert!(!mac_eq(&[1, 2, 3], &[1, 2, 4]));
    }
}
