//! Bus URLs: how a user names a CAN bus on the command line.
//!
//! | URL | bus |
//! |---|---|
//! | `socketcan:IFACE` | the SocketCAN interface `IFACE` (`vcan0`, `can0`) |
//! | `udp` | python-can's `udp_multicast` default group, 239.74.163.2:43113, on loopback |
//! | `udp:GROUP` / `udp:GROUP:PORT` | another IPv4 multicast group (port 43113 unless given), on loopback |
//! | `udp:GROUP:PORT@ADDR` | the same group on the interface that has the address `ADDR` (leaves the host!) |
//! | `udp+batch`, `udp+batch:GROUP:PORT[@ADDR]` | the same UDP buses, each send's frames in one datagram ([`Packing::Batch`]: evsil's processes only) |
//! | `mem:NAME` | an in-process bus, for tests of the shells |
//! | `auto` | `socketcan:vcan0` if that interface exists, else `udp` |

use crate::BusError;
use core::fmt;
use core::str::FromStr;
use std::net::Ipv4Addr;

/// python-can's default IPv4 group for `udp_multicast`.
pub const DEFAULT_UDP_GROUP: Ipv4Addr = Ipv4Addr::new(239, 74, 163, 2);
/// python-can's default port for `udp_multicast`.
pub const DEFAULT_UDP_PORT: u16 = 43113;
/// The SocketCAN interface `auto` looks for.
pub const AUTO_SOCKETCAN_IFACE: &str = "vcan0";

/// Longest Linux interface name (`IFNAMSIZ` less the NUL).
const IFNAME_MAX: usize = 15;

/// How frames are put into UDP datagrams.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Packing {
    /// One frame per datagram, as python-can's `udp_multicast` sends and
    /// reads them: every python-can peer can take part.
    #[default]
    Frame,
    /// The frames of one send (a node's tick, [`crate::BusTx::send_batch`])
    /// in one datagram: python-can messages one after the other, up to
    /// python-can's 4096-byte datagram, so a lockstep tick is two datagrams
    /// instead of one per frame (the kernel's work per datagram is what
    /// bounds a lockstep tick over UDP: docs/protocol.md). python-can
    /// peers may still send (their datagrams hold one message, a batch of
    /// one), but cannot read the batches (python-can rejects the bytes after
    /// the first message): for runs of evsil's own processes, such as
    /// regression suites in CI. URL scheme `udp+batch` (the URL stays free
    /// of shell wildcards: `?` would need quoting in every shell).
    Batch,
}

/// Where a UDP multicast bus lives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct UdpConfig {
    /// IPv4 multicast group (224.0.0.0/4).
    pub group: Ipv4Addr,
    /// UDP port every peer binds.
    pub port: u16,
    /// Address of the interface to send and join on; `None` is loopback
    /// (127.0.0.1, TTL 0: nothing leaves the host).
    pub iface: Option<Ipv4Addr>,
    /// One frame per datagram (python-can's) or one send per datagram.
    pub packing: Packing,
}

impl Default for UdpConfig {
    fn default() -> Self {
        Self { group: DEFAULT_UDP_GROUP, port: DEFAULT_UDP_PORT, iface: None, packing: Packing::Frame }
    }
}

impl UdpConfig {
    /// The interface address multicast is sent and joined on.
    pub fn iface_addr(&self) -> Ipv4Addr {
        self.iface.unwrap_or(Ipv4Addr::LOCALHOST)
    }

    /// True when the bus stays on this host (loopback interface).
    pub fn is_loopback(&self) -> bool {
        self.iface_addr().is_loopback()
    }

    /// Multicast TTL: 0 on loopback (the kernel still loops datagrams back to
    /// local sockets but never routes them), 1 on a named interface (the LAN
    /// segment, never beyond a router).
    pub fn ttl(&self) -> u32 {
        if self.is_loopback() {
            0
        } else {
            1
        }
    }
}

/// A parsed bus URL.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum BusUrl {
    /// `socketcan:IFACE`.
    SocketCan {
        /// Interface name.
        iface: String,
    },
    /// `udp[:GROUP[:PORT]][@ADDR]`, or `udp+batch...` for [`Packing::Batch`].
    Udp(UdpConfig),
    /// `mem:NAME`.
    Mem {
        /// Bus name; endpoints with the same name in one process share the bus.
        name: String,
    },
    /// `auto`: resolved by [`BusUrl::resolve`] when the bus is opened.
    Auto,
}

impl BusUrl {
    /// The default UDP bus (python-can's default group and port, loopback).
    pub fn udp_default() -> Self {
        Self::Udp(UdpConfig::default())
    }

    /// A new in-process bus that no other `mem:` URL in this process names
    /// (`mem:fresh-PID-N`): each call gives another bus, so tests running in
    /// parallel threads never see each other's frames.
    pub fn fresh_mem() -> Self {
        static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        Self::Mem { name: format!("fresh-{}-{n}", std::process::id()) }
    }

    /// `auto` becomes `socketcan:vcan0` when this network namespace has an
    /// interface `vcan0`, else `udp`; every other URL stays as it is.
    pub fn resolve(&self) -> BusUrl {
        match self {
            Self::Auto => {
                if interface_exists(AUTO_SOCKETCAN_IFACE) {
                    Self::SocketCan { iface: AUTO_SOCKETCAN_IFACE.to_string() }
                } else {
                    Self::udp_default()
                }
            }
            other => other.clone(),
        }
    }
}

impl BusUrl {
    /// Checks, without opening anything, that this bus can be opened here:
    /// a SocketCAN interface (after [`BusUrl::resolve`]) must exist in this
    /// network namespace. UDP and in-process buses need nothing beforehand.
    pub fn check_available(&self) -> Result<(), BusError> {
        match self.resolve() {
            Self::SocketCan { iface } if !interface_exists(&iface) => {
                Err(BusError::NoSuchInterface { iface })
            }
            _ => Ok(()),
        }
    }
}

/// True if this network namespace has an interface of that name (sysfs may
/// show another namespace's, so ask the kernel).
pub(crate) fn interface_exists(name: &str) -> bool {
    match std::ffi::CString::new(name) {
        // SAFETY: a valid NUL-terminated string for the duration of the call.
        Ok(c) => (unsafe { libc::if_nametoindex(c.as_ptr()) }) != 0,
        Err(_) => false,
    }
}

fn bad(url: &str, reason: impl Into<String>) -> BusError {
    BusError::BadUrl { url: url.to_string(), reason: reason.into() }
}

fn parse_group(url: &str, s: &str) -> Result<Ipv4Addr, BusError> {
    let group: Ipv4Addr = s.parse().map_err(|_| {
        bad(url, format!("{s:?} is not an IPv4 address (only IPv4 groups are supported, e.g. 239.74.163.2)"))
    })?;
    if !group.is_multicast() {
        return Err(bad(url, format!("{group} is not a multicast group (224.0.0.0 to 239.255.255.255)")));
    }
    Ok(group)
}

fn parse_udp(url: &str, rest: &str) -> Result<UdpConfig, BusError> {
    let mut cfg = UdpConfig::default();
    let (addr_part, iface_part) = match rest.split_once('@') {
        Some((a, i)) => (a, Some(i)),
        None => (rest, None),
    };
    if !addr_part.is_empty() {
        let (group, port) = match addr_part.split_once(':') {
            Some((g, p)) => (g, Some(p)),
            None => (addr_part, None),
        };
        if !group.is_empty() {
            cfg.group = parse_group(url, group)?;
        }
        if let Some(p) = port {
            cfg.port = p
                .parse::<u16>()
                .ok()
                .filter(|p| *p != 0)
                .ok_or_else(|| bad(url, format!("{p:?} is not a UDP port (1 to 65535)")))?;
        }
    }
    if let Some(i) = iface_part {
        let addr: Ipv4Addr = i.parse().map_err(|_| {
            bad(url, format!("{i:?} after '@' must be the IPv4 address of an interface, e.g. 127.0.0.1"))
        })?;
        if addr.is_unspecified() || addr.is_multicast() || addr.is_broadcast() {
            return Err(bad(url, format!("{addr} is not the address of an interface")));
        }
        cfg.iface = Some(addr);
    }
    Ok(cfg)
}

fn parse_iface(url: &str, iface: &str) -> Result<String, BusError> {
    if iface.is_empty() {
        return Err(bad(url, "missing interface name: write socketcan:vcan0"));
    }
    if iface.len() > IFNAME_MAX {
        return Err(bad(url, format!("interface names have at most {IFNAME_MAX} characters")));
    }
    if iface.chars().any(|c| c.is_whitespace() || c == '/' || c == ':' || c.is_control()) {
        return Err(bad(url, format!("{iface:?} is not a valid interface name")));
    }
    Ok(iface.to_string())
}

impl FromStr for BusUrl {
    type Err = BusError;

    fn from_str(url: &str) -> Result<Self, Self::Err> {
        let s = url.trim();
        let (scheme, rest) = match s.split_once(':') {
            Some((a, b)) => (a, Some(b)),
            None => (s, None),
        };
        let (scheme, packing) = match scheme {
            "udp+batch" => ("udp", Packing::Batch),
            other => (other, Packing::Frame),
        };
        match (scheme, rest) {
            ("auto", None) => Ok(Self::Auto),
            ("udp", None) => Ok(Self::Udp(UdpConfig { packing, ..UdpConfig::default() })),
            ("udp", Some(r)) => Ok(Self::Udp(UdpConfig { packing, ..parse_udp(url, r)? })),
            ("socketcan", Some(r)) => Ok(Self::SocketCan { iface: parse_iface(url, r)? }),
            ("socketcan", None) => Err(bad(url, "missing interface name: write socketcan:vcan0")),
            ("mem", Some(r)) if !r.is_empty() => Ok(Self::Mem { name: r.to_string() }),
            ("mem", _) => Err(bad(url, "missing bus name: write mem:NAME")),
            _ => Err(BusError::UnknownScheme { url: url.to_string() }),
        }
    }
}

impl fmt::Display for BusUrl {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::SocketCan { iface } => write!(f, "socketcan:{iface}"),
            Self::Udp(c) => {
                let scheme = match c.packing {
                    Packing::Frame => "udp",
                    Packing::Batch => "udp+batch",
                };
                write!(f, "{scheme}:{}:{}", c.group, c.port)?;
                if let Some(i) = c.iface {
                    write!(f, "@{i}")?;
                }
                Ok(())
            }
            Self::Mem { name } => write!(f, "mem:{name}"),
            Self::Auto => f.write_str("auto"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<BusUrl, BusError> {
        s.parse()
    }

    #[test]
    fn parses_every_form() -> Result<(), BusError> {
        assert_eq!(parse("socketcan:vcan0")?, BusUrl::SocketCan { iface: "vcan0".into() });
        assert_eq!(parse("udp")?, BusUrl::udp_default());
        assert_eq!(
            parse("udp:239.1.2.3:5000")?,
            BusUrl::Udp(UdpConfig { group: Ipv4Addr::new(239, 1, 2, 3), port: 5000, ..UdpConfig::default() })
        );
        assert_eq!(
            parse("udp:239.1.2.3")?,
            BusUrl::Udp(UdpConfig {
                group: Ipv4Addr::new(239, 1, 2, 3),
                port: 43113,
                ..UdpConfig::default()
            })
        );
        assert_eq!(
            parse("udp+batch")?,
            BusUrl::Udp(UdpConfig { packing: Packing::Batch, ..UdpConfig::default() })
        );
        assert_eq!(
            parse("udp+batch:239.1.2.3:5000@10.0.0.1")?,
            BusUrl::Udp(UdpConfig {
                group: Ipv4Addr::new(239, 1, 2, 3),
                port: 5000,
                iface: Some(Ipv4Addr::new(10, 0, 0, 1)),
                packing: Packing::Batch,
            })
        );
        assert_eq!(
            parse("udp:239.1.2.3:5000@192.168.7.2")?,
            BusUrl::Udp(UdpConfig {
                group: Ipv4Addr::new(239, 1, 2, 3),
                port: 5000,
                iface: Some(Ipv4Addr::new(192, 168, 7, 2)),
                packing: Packing::Frame,
            })
        );
        assert_eq!(parse("mem:bench")?, BusUrl::Mem { name: "bench".into() });
        assert_eq!(parse("auto")?, BusUrl::Auto);
        Ok(())
    }

    #[test]
    fn display_round_trips() -> Result<(), BusError> {
        for s in [
            "socketcan:can0",
            "udp:239.74.163.2:43113",
            "udp:239.1.1.1:9@10.0.0.1",
            "udp+batch:239.1.1.1:9@10.0.0.1",
            "udp+batch:239.74.163.2:43113",
            "mem:x",
            "auto",
        ] {
            assert_eq!(parse(s)?.to_string(), s);
            assert_eq!(parse(&parse(s)?.to_string())?, parse(s)?);
        }
        Ok(())
    }

    #[test]
    fn rejects_with_reasons() {
        for (s, needle) in [
            ("udp:10.0.0.1:5000", "not a multicast group"),
            ("udp:239.1.1.1:0", "not a UDP port"),
            ("udp:239.1.1.1:99999", "not a UDP port"),
            ("udp:ff15::1", "IPv4"),
            ("udp:239.1.1.1:5000@eth0", "IPv4 address of an interface"),
            ("socketcan:", "missing interface"),
            ("socketcan", "missing interface"),
            ("socketcan:averyveryverylongname", "at most 15"),
            ("mem:", "missing bus name"),
            ("tcp:1.2.3.4", "unknown bus"),
            ("udp+batch:10.0.0.1", "not a multicast group"),
            ("socketcan+batch:vcan0", "unknown bus"),
            ("udp?batch", "unknown bus"),
            ("", "unknown bus"),
        ] {
            match parse(s) {
                Ok(u) => panic!("{s:?} parsed as {u:?}"),
                Err(e) => assert!(e.to_string().contains(needle), "{s:?}: {e}"),
            }
        }
    }

    #[test]
    fn a_missing_socketcan_interface_is_found_before_opening() -> Result<(), BusError> {
        let e =
            parse("socketcan:nosuch9")?.check_available().err().map(|e| e.to_string()).unwrap_or_default();
        assert!(e.contains("nosuch9 does not exist") && e.contains("--bus udp"), "{e}");
        parse("socketcan:lo")?.check_available()?; // exists (not CAN: opening says so)
        parse("udp")?.check_available()?;
        parse("auto")?.check_available()?;
        parse("mem:x")?.check_available()
    }

    #[test]
    fn loopback_has_ttl_zero() {
        let c = UdpConfig::default();
        assert!(c.is_loopback());
        assert_eq!(c.ttl(), 0);
        let c = UdpConfig { iface: Some(Ipv4Addr::new(192, 168, 1, 2)), ..c };
        assert_eq!(c.ttl(), 1);
    }
}

#[cfg(test)]
mod fresh_tests {
    use super::BusUrl;

    #[test]
    fn fresh_mem_buses_are_distinct() {
        let (a, b) = (BusUrl::fresh_mem(), BusUrl::fresh_mem());
        assert!(matches!(a, BusUrl::Mem { .. }));
        assert_ne!(a, b, "two fresh buses must not share a name");
    }
}
