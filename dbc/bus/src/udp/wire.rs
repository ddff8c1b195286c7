//! The datagram format of python-can's `udp_multicast` interface.
//!
//! One MessagePack map per datagram, as `can.interfaces.udp_multicast.utils.pack_message`
//! writes it with msgpack-python (`use_bin_type=True`, smallest integer
//! encodings, floats as float64), keys in this order:
//!
//! `timestamp` (float64, seconds), `arbitration_id`, `is_extended_id`,
//! `is_remote_frame`, `is_error_frame`, `channel` (nil or str), `dlc`,
//! `data` (bin), `is_fd`, `bitrate_switch`, `error_state_indicator`.
//!
//! The encoder writes exactly those bytes. The decoder accepts what
//! python-can's receiver (`can.Message(check=True, **map)`, timestamp
//! replaced by the receive time) accepts: any key order, any key missing
//! (python-can's defaults: `is_extended_id` true, `dlc` the data length),
//! booleans as bool, int, float or nil, integral floats for IDs and DLCs,
//! `data` as bin or as an array of byte values. It rejects what python-can
//! rejects (unknown keys, DLC and data disagreeing, data on a remote frame,
//! IDs out of range, trailing bytes), and reports CAN FD frames separately
//! because they are valid but this bench carries classic CAN only.

use evsil_dbc::{CanFrame, CanId};

/// What a datagram held, when it was not a classic frame.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    /// Not a python-can message: the reason.
    #[error("malformed datagram: {0}")]
    Malformed(&'static str),
    /// A valid CAN FD message (classic CAN only here).
    #[error("CAN FD frame (this bus carries classic CAN only)")]
    CanFd,
}

/// A decoded datagram.
#[derive(Debug, Clone, PartialEq)]
pub struct WireFrame {
    /// The frame.
    pub frame: CanFrame,
    /// The sender's timestamp, seconds since the epoch, if it sent a number.
    /// (python-can ignores it and uses the receive time; so do the transports.)
    pub timestamp: Option<f64>,
}

// ---- encoder ---------------------------------------------------------------

fn put_str(out: &mut Vec<u8>, s: &str) {
    let n = s.len();
    if n < 32 {
        out.push(0xA0 | n as u8);
    } else if n <= 0xFF {
        out.push(0xD9);
        out.push(n as u8);
    } else if n <= 0xFFFF {
        out.push(0xDA);
        out.extend_from_slice(&(n as u16).to_be_bytes());
    } else {
        out.push(0xDB);
        out.extend_from_slice(&(n as u32).to_be_bytes());
    }
    out.extend_from_slice(s.as_bytes());
}

/// msgpack-python's choice for a non-negative int: the smallest encoding.
fn put_uint(out: &mut Vec<u8>, v: u64) {
    if v < 0x80 {
        out.push(v as u8);
    } else if v <= 0xFF {
        out.push(0xCC);
        out.push(v as u8);
    } else if v <= 0xFFFF {
        out.push(0xCD);
        out.extend_from_slice(&(v as u16).to_be_bytes());
    } else if v <= 0xFFFF_FFFF {
        out.push(0xCE);
        out.extend_from_slice(&(v as u32).to_be_bytes());
    } else {
        out.push(0xCF);
        out.extend_from_slice(&v.to_be_bytes());
    }
}

fn put_bool(out: &mut Vec<u8>, b: bool) {
    out.push(if b { 0xC3 } else { 0xC2 });
}

fn put_bin(out: &mut Vec<u8>, data: &[u8]) {
    // Classic frames carry at most 8 bytes: bin 8 always suffices.
    out.push(0xC4);
    out.push(data.len() as u8);
    out.extend_from_slice(data);
}

/// Appends the datagram python-can would send for this frame, with the given
/// timestamp (seconds since the epoch) and channel (`None`: nil, as a
/// python-can `Message` without a channel).
///
/// Error frames go out as python-can's SocketCAN interface presents kernel
/// error frames: `is_error_frame` true, the error class as the arbitration ID
/// (standard format when it fits 11 bits), the 8 detail bytes as data.
pub fn encode(frame: &CanFrame, timestamp: f64, channel: Option<&str>, out: &mut Vec<u8>) {
    use evsil_dbc::FrameKind;
    let (arb_id, extended) = match frame.kind() {
        FrameKind::Error => {
            let class = frame.id().raw();
            (class, class > 0x7FF)
        }
        _ => (frame.id().raw(), frame.id().is_extended()),
    };
    out.push(0x8B); // fixmap, 11 entries
    put_str(out, "timestamp");
    out.push(0xCB);
    out.extend_from_slice(&timestamp.to_bits().to_be_bytes());
    put_str(out, "arbitration_id");
    put_uint(out, u64::from(arb_id));
    put_str(out, "is_extended_id");
    put_bool(out, extended);
    put_str(out, "is_remote_frame");
    put_bool(out, frame.kind() == FrameKind::Remote);
    put_str(out, "is_error_frame");
    put_bool(out, frame.kind() == FrameKind::Error);
    put_str(out, "channel");
    match channel {
        Some(c) => put_str(out, c),
        None => out.push(0xC0),
    }
    put_str(out, "dlc");
    put_uint(out, frame.len() as u64);
    put_str(out, "data");
    put_bin(out, frame.data());
    put_str(out, "is_fd");
    put_bool(out, false);
    put_str(out, "bitrate_switch");
    put_bool(out, false);
    put_str(out, "error_state_indicator");
    put_bool(out, false);
}

// ---- decoder ---------------------------------------------------------------

/// Deepest nesting of arrays/maps skipped inside a value (the `channel`
/// could be anything); deeper is malformed rather than a stack overflow.
const MAX_DEPTH: u32 = 8;

struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
}

/// A scalar value as far as this format cares.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Value<'a> {
    Nil,
    Bool(bool),
    Int(i128),
    Float(f64),
    Str(&'a [u8]),
    Bin(&'a [u8]),
    /// An array: its element count and where its elements start.
    Array(usize, usize),
    /// Anything else (a map, an extension type); already skipped.
    Other,
}

type R<T> = Result<T, WireError>;
const TRUNCATED: WireError = WireError::Malformed("truncated");

impl<'a> Reader<'a> {
    fn byte(&mut self) -> R<u8> {
        let b = *self.buf.get(self.pos).ok_or(TRUNCATED)?;
        self.pos += 1;
        Ok(b)
    }

    fn take(&mut self, n: usize) -> R<&'a [u8]> {
        let end = self.pos.checked_add(n).ok_or(TRUNCATED)?;
        let s = self.buf.get(self.pos..end).ok_or(TRUNCATED)?;
        self.pos = end;
        Ok(s)
    }

    fn be<const N: usize>(&mut self) -> R<[u8; N]> {
        let s = self.take(N)?;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        Ok(a)
    }

    fn len8(&mut self) -> R<usize> {
        Ok(usize::from(self.byte()?))
    }
    fn len16(&mut self) -> R<usize> {
        Ok(usize::from(u16::from_be_bytes(self.be()?)))
    }
    fn len32(&mut self) -> R<usize> {
        Ok(u32::from_be_bytes(self.be()?) as usize)
    }

    /// Reads one value; arrays are left for the caller (`Array` points at
    /// their elements) unless `skip_containers`, maps and extensions are
    /// always skipped.
    fn value(&mut self, depth: u32) -> R<Value<'a>> {
        let m = self.byte()?;
        Ok(match m {
            0x00..=0x7F => Value::Int(i128::from(m)),
            0x80..=0x8F => self.skip_map(usize::from(m & 0x0F), depth)?,
            0x90..=0x9F => Value::Array(usize::from(m & 0x0F), self.pos),
            0xA0..=0xBF => Value::Str(self.take(usize::from(m & 0x1F))?),
            0xC0 => Value::Nil,
            0xC1 => return Err(WireError::Malformed("reserved byte 0xC1")),
            0xC2 => Value::Bool(false),
            0xC3 => Value::Bool(true),
            0xC4 => {
                let n = self.len8()?;
                Value::Bin(self.take(n)?)
            }
            0xC5 => {
                let n = self.len16()?;
                Value::Bin(self.take(n)?)
            }
            0xC6 => {
                let n = self.len32()?;
                Value::Bin(self.take(n)?)
            }
            0xC7 => {
                let n = self.len8()?;
                self.take(n.saturating_add(1))?;
                Value::Other
            }
            0xC8 => {
                let n = self.len16()?;
                self.take(n.saturating_add(1))?;
                Value::Other
            }
            0xC9 => {
                let n = self.len32()?;
                self.take(n.saturating_add(1))?;
                Value::Other
            }
            0xCA => Value::Float(f64::from(f32::from_be_bytes(self.be()?))),
            0xCB => Value::Float(f64::from_be_bytes(self.be()?)),
            0xCC => Value::Int(i128::from(self.byte()?)),
            0xCD => Value::Int(i128::from(u16::from_be_bytes(self.be()?))),
            0xCE => Value::Int(i128::from(u32::from_be_bytes(self.be()?))),
            0xCF => Value::Int(i128::from(u64::from_be_bytes(self.be()?))),
            0xD0 => Value::Int(i128::from(i8::from_be_bytes(self.be()?))),
            0xD1 => Value::Int(i128::from(i16::from_be_bytes(self.be()?))),
            0xD2 => Value::Int(i128::from(i32::from_be_bytes(self.be()?))),
            0xD3 => Value::Int(i128::from(i64::from_be_bytes(self.be()?))),
            0xD4..=0xD8 => {
                // fixext 1, 2, 4, 8, 16: type byte + payload
                let n = 1usize << (m - 0xD4);
                self.take(n + 1)?;
                Value::Other
            }
            0xD9 => {
                let n = self.len8()?;
                Value::Str(self.take(n)?)
            }
            0xDA => {
                let n = self.len16()?;
                Value::Str(self.take(n)?)
            }
            0xDB => {
                let n = self.len32()?;
                Value::Str(self.take(n)?)
            }
            0xDC => {
                let n = self.len16()?;
                Value::Array(n, self.pos)
            }
            0xDD => {
                let n = self.len32()?;
                Value::Array(n, self.pos)
            }
            0xDE => {
                let n = self.len16()?;
                self.skip_map(n, depth)?
            }
            0xDF => {
                let n = self.len32()?;
                self.skip_map(n, depth)?
            }
            0xE0..=0xFF => Value::Int(i128::from(m as i8)),
        })
    }

    fn skip_value(&mut self, depth: u32) -> R<()> {
        if depth > MAX_DEPTH {
            return Err(WireError::Malformed("nested too deeply"));
        }
        if let Value::Array(n, _) = self.value(depth)? {
            for _ in 0..n {
                self.skip_value(depth + 1)?;
            }
        }
        Ok(())
    }

    fn skip_map(&mut self, n: usize, depth: u32) -> R<Value<'a>> {
        if depth >= MAX_DEPTH {
            return Err(WireError::Malformed("nested too deeply"));
        }
        for _ in 0..n {
            self.skip_value(depth + 1)?;
            self.skip_value(depth + 1)?;
        }
        Ok(Value::Other)
    }
}

/// Python truthiness, for the types python-can peers plausibly send.
fn truthy(v: Value<'_>) -> R<bool> {
    match v {
        Value::Nil => Ok(false),
        Value::Bool(b) => Ok(b),
        Value::Int(i) => Ok(i != 0),
        Value::Float(f) => Ok(f != 0.0),
        _ => Err(WireError::Malformed("a flag is neither bool, number nor nil")),
    }
}

/// An integer (or an integral float, which python-can's checks also pass).
fn integer(v: Value<'_>, what: &'static str) -> R<i128> {
    match v {
        Value::Int(i) => Ok(i),
        Value::Float(f) if f.is_finite() && f.fract() == 0.0 && f.abs() < 1e18 => Ok(f as i128),
        _ => Err(WireError::Malformed(what)),
    }
}

#[derive(Default)]
struct Fields {
    timestamp: Option<f64>,
    arbitration_id: Option<i128>,
    is_extended_id: Option<bool>,
    is_remote_frame: bool,
    is_error_frame: bool,
    dlc: Option<i128>,
    data: ([u8; 8], usize),
    data_too_long: bool,
    is_fd: bool,
    bitrate_switch: bool,
    error_state_indicator: bool,
}

fn read_data(rd: &mut Reader<'_>, v: Value<'_>, f: &mut Fields) -> R<()> {
    let put = |f: &mut Fields, bytes: &mut dyn Iterator<Item = u8>| {
        let mut n = 0;
        f.data_too_long = false;
        for b in bytes {
            match f.data.0.get_mut(n) {
                Some(slot) => *slot = b,
                None => f.data_too_long = true,
            }
            n += 1;
        }
        f.data.1 = n.min(8);
    };
    match v {
        Value::Nil => put(f, &mut core::iter::empty()),
        Value::Bin(b) => put(f, &mut b.iter().copied()),
        Value::Array(n, _) => {
            // bytearray([..]) accepts a list of ints 0..=255.
            let mut bytes = Vec::with_capacity(n.min(64));
            for _ in 0..n {
                match rd.value(1)? {
                    Value::Int(i) if (0..=255).contains(&i) => bytes.push(i as u8),
                    _ => return Err(WireError::Malformed("data array holds something else than bytes")),
                }
            }
            put(f, &mut bytes.into_iter());
        }
        _ => return Err(WireError::Malformed("data is not bytes")),
    }
    Ok(())
}

/// Decodes one datagram. Never panics, whatever the bytes.
pub fn decode(buf: &[u8]) -> Result<WireFrame, WireError> {
    let (frame, used) = decode_next(buf);
    let frame = frame?;
    if used != buf.len() {
        return Err(WireError::Malformed("trailing bytes after the message"));
    }
    Ok(frame)
}

/// Decodes the message at the start of `buf`, which may hold more after it
/// (a batched datagram, [`crate::Packing::Batch`]: python-can messages one
/// after the other). Returns the frame and the bytes the message took; when
/// the message could not be read to its end (malformed), where the next one
/// starts is unknown and the bytes taken are all of `buf`.
pub fn decode_next(buf: &[u8]) -> (Result<WireFrame, WireError>, usize) {
    if let Some((f, used)) = read_packed(buf) {
        return (to_frame(f), used);
    }
    decode_next_general(buf)
}

/// True when `buf` is a readable message followed by more bytes: what a
/// batched sender ([`crate::Packing::Batch`]) sends, and python-can rejects.
pub fn is_batch(buf: &[u8]) -> bool {
    let (first, used) = decode_next(buf);
    first.is_ok() && used < buf.len()
}

/// [`decode_next`] without the fast path (the tests hold the two equal).
fn decode_next_general(buf: &[u8]) -> (Result<WireFrame, WireError>, usize) {
    let mut rd = Reader { buf, pos: 0 };
    match read_message(&mut rd) {
        Ok(f) => (to_frame(f), rd.pos),
        Err(e) => (Err(e), buf.len()),
    }
}

/// The exact layout `pack_message` writes (and [`encode`]): these keys in
/// this order, nil channel, smallest unsigned integers, bool flags, bin8
/// data. Nearly every datagram is one, and this reads it without the general
/// parser's key matching (the recorder and both nodes decode every frame of
/// a lockstep tick). Anything else gives `None` and goes the general way,
/// which gives the same fields for these bytes.
fn read_packed(buf: &[u8]) -> Option<(Fields, usize)> {
    struct Cursor<'a>(&'a [u8], usize);
    impl<'a> Cursor<'a> {
        fn take(&mut self, n: usize) -> Option<&'a [u8]> {
            let s = self.0.get(self.1..self.1.checked_add(n)?)?;
            self.1 += n;
            Some(s)
        }
        fn key(&mut self, k: &[u8]) -> Option<()> {
            (self.take(k.len())? == k).then_some(())
        }
        fn byte(&mut self) -> Option<u8> {
            self.take(1)?.first().copied()
        }
        fn flag(&mut self) -> Option<bool> {
            match self.byte()? {
                0xC2 => Some(false),
                0xC3 => Some(true),
                _ => None,
            }
        }
        fn uint(&mut self) -> Option<i128> {
            let be = |s: &[u8]| s.iter().fold(0i128, |v, b| v << 8 | i128::from(*b));
            match self.byte()? {
                b @ 0x00..=0x7F => Some(i128::from(b)),
                0xCC => Some(be(self.take(1)?)),
                0xCD => Some(be(self.take(2)?)),
                0xCE => Some(be(self.take(4)?)),
                0xCF => Some(be(self.take(8)?)),
                _ => None,
            }
        }
    }
    let mut c = Cursor(buf, 0);
    c.key(b"\x8B\xA9timestamp\xCB")?;
    let mut ts = [0u8; 8];
    ts.copy_from_slice(c.take(8)?);
    c.key(b"\xAEarbitration_id")?;
    let arbitration_id = c.uint()?;
    c.key(b"\xAEis_extended_id")?;
    let is_extended_id = c.flag()?;
    c.key(b"\xAFis_remote_frame")?;
    let is_remote_frame = c.flag()?;
    c.key(b"\xAEis_error_frame")?;
    let is_error_frame = c.flag()?;
    c.key(b"\xA7channel\xC0\xA3dlc")?;
    let dlc = c.uint()?;
    c.key(b"\xA4data\xC4")?;
    let n = usize::from(c.byte()?);
    let bytes = c.take(n)?;
    c.key(b"\xA5is_fd")?;
    let is_fd = c.flag()?;
    c.key(b"\xAEbitrate_switch")?;
    let bitrate_switch = c.flag()?;
    c.key(b"\xB5error_state_indicator")?;
    let error_state_indicator = c.flag()?;
    let mut data = [0u8; 8];
    let kept = n.min(8);
    data.get_mut(..kept)?.copy_from_slice(bytes.get(..kept)?);
    let f = Fields {
        timestamp: Some(f64::from_bits(u64::from_be_bytes(ts))),
        arbitration_id: Some(arbitration_id),
        is_extended_id: Some(is_extended_id),
        is_remote_frame,
        is_error_frame,
        dlc: Some(dlc),
        data: (data, kept),
        data_too_long: n > 8,
        is_fd,
        bitrate_switch,
        error_state_indicator,
    };
    Some((f, c.1))
}

/// Reads one map's fields; the reader stops right after it.
fn read_message(rd: &mut Reader<'_>) -> Result<Fields, WireError> {
    let m = rd.byte()?;
    let n = match m {
        0x80..=0x8F => usize::from(m & 0x0F),
        0xDE => rd.len16()?,
        0xDF => rd.len32()?,
        _ => return Err(WireError::Malformed("not a map")),
    };
    let mut f = Fields::default();
    for _ in 0..n {
        let key = match rd.value(0)? {
            Value::Str(k) => k,
            _ => return Err(WireError::Malformed("a key is not a string")),
        };
        // Keys are python-can `Message` keyword arguments; others make
        // python-can raise TypeError, so they are malformed here too.
        match key {
            b"timestamp" => {
                // python-can replaces it with the receive time: any value goes.
                let start = rd.pos;
                let v = rd.value(0)?;
                f.timestamp = match v {
                    Value::Float(x) => Some(x),
                    Value::Int(i) => Some(i as f64),
                    Value::Array(..) => {
                        rd.pos = start;
                        rd.skip_value(0)?;
                        None
                    }
                    _ => None,
                };
            }
            b"channel" => rd.skip_value(0)?,
            b"arbitration_id" => {
                f.arbitration_id = Some(integer(rd.value(0)?, "arbitration_id is not an integer")?)
            }
            b"is_extended_id" => f.is_extended_id = Some(truthy(rd.value(0)?)?),
            b"is_remote_frame" => f.is_remote_frame = truthy(rd.value(0)?)?,
            b"is_error_frame" => f.is_error_frame = truthy(rd.value(0)?)?,
            b"is_fd" => f.is_fd = truthy(rd.value(0)?)?,
            b"is_rx" => {
                truthy(rd.value(0)?)?;
            }
            b"bitrate_switch" => f.bitrate_switch = truthy(rd.value(0)?)?,
            b"error_state_indicator" => f.error_state_indicator = truthy(rd.value(0)?)?,
            b"dlc" => {
                f.dlc = match rd.value(0)? {
                    Value::Nil => None,
                    v => Some(integer(v, "dlc is not an integer")?),
                }
            }
            b"data" => {
                let v = rd.value(0)?;
                read_data(rd, v, &mut f)?;
            }
            _ => return Err(WireError::Malformed("unknown key")),
        }
    }
    Ok(f)
}

fn to_frame(f: Fields) -> Result<WireFrame, WireError> {
    // can.Message._check, in its order, then what classic CAN adds.
    if f.is_remote_frame && f.is_error_frame {
        return Err(WireError::Malformed("both a remote and an error frame"));
    }
    if f.is_remote_frame && f.is_fd {
        return Err(WireError::Malformed("CAN FD has no remote frames"));
    }
    let extended = f.is_extended_id.unwrap_or(true);
    let arb = f.arbitration_id.unwrap_or(0);
    if arb < 0 {
        return Err(WireError::Malformed("negative arbitration_id"));
    }
    if (extended && arb >= 0x2000_0000) || (!extended && arb >= 0x800) {
        return Err(WireError::Malformed("arbitration_id out of range for its format"));
    }
    // A remote frame's data is dropped by python-can (and must be empty).
    let data_len = if f.is_remote_frame { 0 } else { f.data.1 };
    if f.is_remote_frame && f.data.1 > 0 {
        return Err(WireError::Malformed("remote frame with data"));
    }
    let dlc = match f.dlc {
        Some(d) => d,
        None if f.data_too_long => 9,
        None => data_len as i128,
    };
    if dlc < 0 {
        return Err(WireError::Malformed("negative dlc"));
    }
    if f.is_fd {
        if dlc > 64 {
            return Err(WireError::Malformed("dlc above 64"));
        }
        return Err(WireError::CanFd);
    }
    if dlc > 8 || f.data_too_long {
        return Err(WireError::Malformed("more than 8 data bytes in a classic frame"));
    }
    if !f.is_remote_frame && dlc != data_len as i128 {
        return Err(WireError::Malformed("dlc and data length disagree"));
    }
    if f.bitrate_switch || f.error_state_indicator {
        return Err(WireError::Malformed("bitrate_switch/error_state_indicator on a classic frame"));
    }
    let id = if extended { CanId::Extended(arb as u32) } else { CanId::Standard(arb as u16) };
    let data = f.data.0.get(..data_len).unwrap_or(&[]);
    let frame = if f.is_error_frame {
        let mut d = [0u8; 8];
        if let Some(slot) = d.get_mut(..data_len) {
            slot.copy_from_slice(data);
        }
        CanFrame::error(arb as u32, d)
    } else if f.is_remote_frame {
        CanFrame::remote(id, dlc as u8)
    } else {
        CanFrame::new(id, data).map_err(|_| WireError::Malformed("more than 8 data bytes"))?
    };
    Ok(WireFrame { frame, timestamp: f.timestamp })
}

#[cfg(test)]
mod tests {
    use super::*;
    use evsil_dbc::{FrameError, FrameKind};

    fn enc(frame: &CanFrame, ts: f64) -> Vec<u8> {
        let mut v = Vec::new();
        encode(frame, ts, None, &mut v);
        v
    }

    // msgpack.packb(pack_message's dict, use_bin_type=True) for
    // can.Message(timestamp=1.5, arbitration_id=0x120, is_extended_id=False, data=[1,2,3]),
    // computed with msgpack-python 1.x.
    const PYTHON_0X120: &str = "8ba974696d657374616d70cb3ff8000000000000ae6172626974726174696f6e5f6964cd0120\
        ae69735f657874656e6465645f6964c2af69735f72656d6f74655f6672616d65c2ae69735f6572726f725f6672616d65c2\
        a76368616e6e656cc0a3646c6303a464617461c403010203a569735f6664c2ae626974726174655f737769746368c2b5657272\
        6f725f73746174655f696e64696361746f72c2";

    fn hex(b: &[u8]) -> String {
        b.iter().map(|x| format!("{x:02x}")).collect()
    }

    /// The fast path reads exactly what the general parser reads, on python-can's own bytes
    /// and on every one-byte change, truncation and extension of them.
    #[test]
    fn the_fast_path_agrees_with_the_general_parser() -> Result<(), FrameError> {
        type Seen = (Result<(CanFrame, Option<u64>), WireError>, usize);
        let seen = |r: (Result<WireFrame, WireError>, usize)| -> Seen {
            (r.0.map(|w| (w.frame, w.timestamp.map(f64::to_bits))), r.1)
        };
        let frames = [
            CanFrame::new(CanId::Standard(0x120), &[1, 2, 3])?,
            CanFrame::new(CanId::Standard(0x7F), &[0xFF; 8])?,
            CanFrame::new(CanId::Standard(0x7FF), &[])?,
            CanFrame::new(CanId::Extended(0x1FFF_FFFF), &[9; 5])?,
            CanFrame::new(CanId::Extended(0x1234), &[7])?,
            CanFrame::remote(CanId::Standard(0x123), 5),
            CanFrame::error(0x40, [0, 4, 0, 0, 0, 0, 0, 0]),
        ];
        let mut seed = 0x9E37_79B9_7F4A_7C15u64;
        let mut fast = 0;
        for f in &frames {
            let good = enc(f, 1_797_904_217.25);
            assert!(read_packed(&good).is_some(), "{f:?} takes the fast path");
            let mut cases = vec![good.clone()];
            for i in 0..good.len() {
                for _ in 0..6 {
                    seed ^= seed << 13;
                    seed ^= seed >> 7;
                    seed ^= seed << 17;
                    let mut m = good.clone();
                    m[i] = seed as u8;
                    cases.push(m);
                }
                let mut m = good.clone();
                m[i] ^= 0x01;
                cases.push(m);
                cases.push(good[..i].to_vec());
            }
            let mut long = good.clone();
            long.extend_from_slice(&good);
            cases.push(long);
            for c in &cases {
                fast += usize::from(read_packed(c).is_some());
                assert_eq!(seen(decode_next(c)), seen(decode_next_general(c)), "{}", hex(c));
            }
        }
        assert!(fast > 500, "the fast path took only {fast} cases");
        Ok(())
    }

    #[test]
    fn decode_next_reads_a_batch_message_by_message() -> Result<(), Box<dyn std::error::Error>> {
        let a = CanFrame::new(CanId::Standard(0x120), &[1, 2, 3])?;
        let b = CanFrame::new(CanId::Extended(0x1ABC_DEF0), &[])?;
        let mut batch = enc(&a, 1.5);
        let first = batch.len();
        batch.extend(enc(&b, 2.5));
        let (f, used) = decode_next(&batch);
        assert_eq!((f?.frame, used), (a, first));
        let (f, used) = decode_next(&batch[first..]);
        assert_eq!((f?.frame, used), (b, batch.len() - first));
        // As one python-can datagram the batch is malformed, as python-can finds it.
        assert_eq!(decode(&batch), Err(WireError::Malformed("trailing bytes after the message")));
        // A message that cannot be read to its end takes the rest: where the next starts is unknown.
        let mut broken = enc(&a, 1.0);
        broken.truncate(broken.len() - 3);
        broken.extend(enc(&b, 1.0));
        let (f, used) = decode_next(&broken);
        assert!(f.is_err());
        assert_eq!(used, broken.len());
        // A CAN FD message is read to its end: the next one still counts.
        let mut fd = PYTHON_0X120
            .as_bytes()
            .chunks(2)
            .map(|h| u8::from_str_radix(std::str::from_utf8(h).unwrap_or("00"), 16).unwrap_or(0))
            .collect::<Vec<u8>>();
        let n = fd.len();
        // is_fd is the second-to-last key: its value c2 (false) becomes c3 (true).
        let at = n - 1 - 1 - "error_state_indicator".len() - 1 - 1 - "bitrate_switch".len() - 1;
        assert_eq!(fd[at], 0xC2);
        fd[at] = 0xC3;
        let (f, used) = decode_next(&fd);
        assert_eq!((f, used), (Err(WireError::CanFd), n));
        Ok(())
    }

    #[test]
    fn encodes_like_msgpack_python() -> Result<(), FrameError> {
        let f = CanFrame::new(CanId::Standard(0x120), &[1, 2, 3])?;
        assert_eq!(hex(&enc(&f, 1.5)), PYTHON_0X120);
        Ok(())
    }

    #[test]
    fn round_trips_every_kind() -> Result<(), Box<dyn std::error::Error>> {
        let frames = [
            CanFrame::new(CanId::Standard(0x7FF), &[0xFF; 8])?,
            CanFrame::new(CanId::Standard(0), &[])?,
            CanFrame::new(CanId::Extended(0x1FFF_FFFF), &[1, 2])?,
            CanFrame::new(CanId::Extended(5), &[9])?,
            CanFrame::remote(CanId::Standard(0x123), 5),
            CanFrame::remote(CanId::Extended(0x123), 0),
            CanFrame::error(0x40, [0, 4, 0, 0, 0, 0, 0, 0]),
            CanFrame::error(0x1000, [1; 8]),
        ];
        for f in frames {
            let w = decode(&enc(&f, 1.0))?;
            assert_eq!(w.frame, f);
            assert_eq!(w.timestamp, Some(1.0));
        }
        Ok(())
    }

    #[test]
    fn accepts_what_python_can_accepts() -> Result<(), WireError> {
        // {"arbitration_id": 5, "data": [1, 2]}: extended by default, dlc from the data.
        let b = [
            0x82, 0xAE, b'a', b'r', b'b', b'i', b't', b'r', b'a', b't', b'i', b'o', b'n', b'_', b'i', b'd',
            0x05, 0xA4, b'd', b'a', b't', b'a', 0x92, 0x01, 0x02,
        ];
        let w = decode(&b)?;
        assert_eq!(w.frame.id(), CanId::Extended(5));
        assert_eq!(w.frame.data(), &[1, 2]);
        assert_eq!(w.frame.kind(), FrameKind::Data);
        // An empty map is a python-can Message() — extended ID 0, no data.
        assert_eq!(decode(&[0x80])?.frame.id(), CanId::Extended(0));
        Ok(())
    }

    #[test]
    fn rejects_what_python_can_rejects() -> Result<(), FrameError> {
        let good = enc(&CanFrame::new(CanId::Standard(0x120), &[1, 2, 3])?, 0.0);
        // Trailing byte.
        let mut b = good.clone();
        b.push(0);
        assert!(matches!(decode(&b), Err(WireError::Malformed(_))));
        // Every truncation.
        for n in 0..good.len() {
            assert!(decode(&good[..n]).is_err(), "truncated at {n} accepted");
        }
        // dlc 4 with 3 data bytes: the "dlc" value is the byte after "dlc".
        let mut b = good.clone();
        if let Some(i) = b.windows(4).position(|w| w == b"\xa3dlc") {
            b[i + 4] = 4;
        }
        assert_eq!(decode(&b), Err(WireError::Malformed("dlc and data length disagree")));
        // is_fd true
        let mut b = good.clone();
        if let Some(i) = b.windows(6).position(|w| w == b"\xa5is_fd") {
            b[i + 6] = 0xC3;
        }
        assert_eq!(decode(&b), Err(WireError::CanFd));
        Ok(())
    }

    #[test]
    fn survives_hostile_nesting() {
        // A key "channel" whose value nests arrays 10 000 deep.
        let mut b = vec![0x81, 0xA7];
        b.extend_from_slice(b"channel");
        b.extend(std::iter::repeat_n(0x91, 10_000));
        b.push(0xC0);
        assert!(decode(&b).is_err());
        // A huge declared length.
        assert!(decode(&[0xDF, 0xFF, 0xFF, 0xFF, 0xFF]).is_err());
        assert!(decode(&[0x81, 0xA4, b'd', b'a', b't', b'a', 0xDD, 0xFF, 0xFF, 0xFF, 0xFF]).is_err());
    }
}
