//! The floor under lockstep over UDP: a bare UDP multicast ping-pong between
//! two processes on this machine (loopback), no CAN, no protocol, no model.
//! A lockstep tick is at least one such round trip (the plant's frames out,
//! the VCU's answer back); `bench/macro.py` sets the two side by side.
//!
//! Runs ONLY inside `scripts/netns-run` (where loopback is the only
//! interface): the sockets join and send on the default interface, which
//! must not be a real network. It refuses elsewhere.
//!
//! ```sh
//! cargo bench -p evsil-tests --bench udp_pingpong --no-run
//! scripts/netns-run target/release/deps/udp_pingpong-HASH [--rounds 20000] [--json OUT]
//! ```
//!
//! The parent sends a 16-byte datagram to group A; a child process (this
//! binary with `--pong`) answers each on group B. Blocking `recv` on both
//! sides, as a lockstep node waits for the next frame: one wake-up, one
//! `recvfrom` and one `sendto` per side per round trip.
//!
//! `--shape OUT,BACK` makes each round trip a lockstep tick's shape instead:
//! OUT datagrams of a python-can frame's size out in one `sendmmsg` (the
//! plant's frames and its tick marker: 6 per CLTC-P tick), BACK datagrams
//! back (the VCU's frames and its ack: 5), each side waiting with `poll` and
//! taking what is queued with `recvmmsg`, the system calls the nodes use.
//! `--listener` adds a third process that joins both groups and only drains
//! them, as the recorder does (after a wake-up it lets 0.5 ms of datagrams
//! gather, as the recorder lets about 4 ticks): the kernel then delivers every
//! datagram twice.
//! A lockstep tick cannot cost less than this floor; `bench/macro.py` sets the
//! tick beside the floor of its own shape.

use evsil_bus::udp::sys::{recv_many, send_many, Received, RECV_BATCH};
use std::net::{Ipv4Addr, SocketAddrV4, UdpSocket};
use std::os::fd::AsRawFd;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

type BoxError = Box<dyn std::error::Error>;

const GROUP_A: Ipv4Addr = Ipv4Addr::new(239, 74, 171, 1);
const GROUP_B: Ipv4Addr = Ipv4Addr::new(239, 74, 171, 2);
const PORT_A: u16 = 53911;
const PORT_B: u16 = 53912;
/// What python-can's `udp_multicast` puts in a datagram for an 8-byte frame
/// (msgpack of timestamp, id, flags, dlc and data), about.
const FRAME_DATAGRAM: usize = 64;

fn only_loopback() -> bool {
    match std::fs::read_dir("/sys/class/net") {
        // sysfs may show the host's interfaces inside a namespace: ask the kernel instead.
        Ok(_) => std::fs::read_to_string("/proc/net/dev")
            .map(|t| t.lines().skip(2).filter_map(|l| l.split(':').next()).all(|n| n.trim() == "lo"))
            .unwrap_or(false),
        Err(_) => false,
    }
}

/// A receiving socket on `group`'s port, shared with the other processes of the
/// benchmark (the listener binds both ports beside the two sides).
fn socket(group: Ipv4Addr, port: u16) -> Result<UdpSocket, BoxError> {
    use socket2::{Domain, Protocol, Socket, Type};
    let raw = Socket::new(Domain::IPV4, Type::DGRAM, Some(Protocol::UDP))?;
    raw.set_reuse_address(true)?;
    raw.bind(&std::net::SocketAddr::V4(SocketAddrV4::new(Ipv4Addr::UNSPECIFIED, port)).into())?;
    let s: UdpSocket = raw.into();
    s.join_multicast_v4(&group, &Ipv4Addr::UNSPECIFIED)?;
    s.set_multicast_loop_v4(true)?;
    s.set_read_timeout(Some(Duration::from_secs(5)))?;
    Ok(s)
}

/// A child tells the parent it has joined (one line on stdout).
fn ready() {
    println!("ready");
}

fn pong() -> Result<(), BoxError> {
    let rx = socket(GROUP_A, PORT_A)?;
    let tx = UdpSocket::bind(SocketAddrV4::new(Ipv4Addr::UNSPECIFIED, 0))?;
    ready();
    let mut buf = [0u8; 64];
    loop {
        let n = match rx.recv(&mut buf) {
            Ok(n) => n,
            Err(_) => return Ok(()), // the parent is gone
        };
        if buf.get(..n) == Some(b"stop") {
            return Ok(());
        }
        tx.send_to(buf.get(..n).unwrap_or(&[]), SocketAddrV4::new(GROUP_B, PORT_B))?;
    }
}

/// Waits until `sock` has a datagram (at most 5 s).
fn wait_readable(sock: &UdpSocket) -> Result<(), BoxError> {
    let mut fds = libc::pollfd { fd: sock.as_raw_fd(), events: libc::POLLIN, revents: 0 };
    // SAFETY: one valid pollfd for the duration of the call.
    match unsafe { libc::poll(&mut fds, 1, 5000) } {
        1.. => Ok(()),
        0 => Err("no datagram within 5 s".into()),
        _ => Err(std::io::Error::last_os_error().into()),
    }
}

const NO_DATAGRAM: Received = Received { len: 0, truncated: false, source: None, kernel_time_ns: None };

/// The `n` datagrams one `recv_many` put into `bufs` (each cut to its length).
fn datagrams<'a>(bufs: &'a [u8], out: &'a [Received], n: usize) -> impl Iterator<Item = &'a [u8]> {
    bufs.chunks_exact(FRAME_DATAGRAM)
        .zip(out)
        .take(n)
        .map(|(c, r)| c.get(..r.len.min(FRAME_DATAGRAM)).unwrap_or(&[]))
}

fn is_stop(d: &[u8]) -> bool {
    d.get(..4) == Some(b"stop")
}

/// Receives until `want` datagrams of round `k` arrived (older ones are dropped);
/// true on "stop".
fn take_round(sock: &UdpSocket, k: u64, want: usize, bufs: &mut [u8]) -> Result<bool, BoxError> {
    let mut got = 0;
    let mut out = [NO_DATAGRAM; RECV_BATCH];
    while got < want {
        wait_readable(sock)?;
        let n = match recv_many(sock.as_raw_fd(), bufs, FRAME_DATAGRAM, &mut out) {
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => 0,
            Err(e) => return Err(e.into()),
        };
        for d in datagrams(bufs, &out, n) {
            if is_stop(d) {
                return Ok(true);
            }
            if d.get(..8) == Some(k.to_le_bytes().as_slice()) {
                got += 1;
            }
        }
    }
    Ok(false)
}

/// Sends `count` datagrams of round `k` in one `sendmmsg`.
fn send_round(sock: &UdpSocket, dest: SocketAddrV4, k: u64, count: usize) -> Result<(), BoxError> {
    let mut d = [0u8; FRAME_DATAGRAM];
    d[..8].copy_from_slice(&k.to_le_bytes());
    let sent = send_many(sock.as_raw_fd(), Some(dest), std::iter::repeat_n(d.as_slice(), count))?;
    if sent != count {
        return Err(format!("sent {sent} of {count} datagrams").into());
    }
    Ok(())
}

/// The answering side of `--shape`: BACK datagrams for every OUT of a round.
fn pong_shaped(out: usize, back: usize) -> Result<(), BoxError> {
    let rx = socket(GROUP_A, PORT_A)?;
    let tx = UdpSocket::bind(SocketAddrV4::new(Ipv4Addr::UNSPECIFIED, 0))?;
    ready();
    let mut bufs = vec![0u8; FRAME_DATAGRAM * RECV_BATCH];
    for k in 0u64.. {
        match take_round(&rx, k, out, &mut bufs) {
            Ok(false) => send_round(&tx, SocketAddrV4::new(GROUP_B, PORT_B), k, back)?,
            // Stopped, or the parent is gone.
            Ok(true) | Err(_) => return Ok(()),
        }
    }
    Ok(())
}

/// How long the listener lets datagrams gather after a wake-up before it
/// drains them: about what the lockstep recorder waits (4 ticks, at most 1 ms;
/// run/src/record/mod.rs `Gather`), so the floor's third process costs what a
/// recorder built that way must.
const LISTENER_GATHER: Duration = Duration::from_micros(500);

/// `--listen`: joins both groups and drains them, as the recorder does.
fn listen() -> Result<(), BoxError> {
    let a = socket(GROUP_A, PORT_A)?;
    let b = socket(GROUP_B, PORT_B)?;
    ready();
    let mut bufs = vec![0u8; FRAME_DATAGRAM * RECV_BATCH];
    let mut out = [NO_DATAGRAM; RECV_BATCH];
    loop {
        let mut fds =
            [a.as_raw_fd(), b.as_raw_fd()].map(|fd| libc::pollfd { fd, events: libc::POLLIN, revents: 0 });
        // SAFETY: two valid pollfds for the duration of the call.
        if unsafe { libc::poll(fds.as_mut_ptr(), 2, 5000) } <= 0 {
            return Ok(()); // quiet for 5 s: the parent is gone
        }
        std::thread::sleep(LISTENER_GATHER);
        for s in [&a, &b] {
            while let Ok(n @ 1..) = recv_many(s.as_raw_fd(), &mut bufs, FRAME_DATAGRAM, &mut out) {
                if datagrams(&bufs, &out, n).any(is_stop) {
                    return Ok(());
                }
            }
        }
    }
}

/// `--shape OUT,BACK`.
fn parse_shape(v: &str) -> Result<(usize, usize), BoxError> {
    let (a, b) = v.split_once(',').ok_or_else(|| format!("--shape {v}: expected OUT,BACK such as 6,5"))?;
    let (a, b): (usize, usize) = (a.trim().parse()?, b.trim().parse()?);
    if !(1..=RECV_BATCH).contains(&a) || !(1..=RECV_BATCH).contains(&b) {
        return Err(format!("--shape {v}: 1..={RECV_BATCH} datagrams each way").into());
    }
    Ok((a, b))
}

fn main() -> Result<(), BoxError> {
    let args: Vec<String> = std::env::args().skip(1).filter(|a| a != "--bench").collect();
    match args.first().map(String::as_str) {
        Some("--pong") => return pong(),
        Some("--pong-shaped") => {
            let (a, b) = parse_shape(args.get(1).map_or("", String::as_str))?;
            return pong_shaped(a, b);
        }
        Some("--listen") => return listen(),
        _ => {}
    }
    if !only_loopback() {
        return Err("refusing: run inside scripts/netns-run (multicast must not reach a real network)".into());
    }
    let mut rounds = 20_000usize;
    let mut json: Option<String> = None;
    let mut shape: Option<(usize, usize)> = None;
    let mut listener = false;
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--rounds" => rounds = it.next().ok_or("--rounds N")?.parse()?,
            "--json" => json = Some(it.next().ok_or("--json OUT")?.clone()),
            "--shape" => shape = Some(parse_shape(it.next().ok_or("--shape OUT,BACK")?)?),
            "--listener" => listener = true,
            other => {
                return Err(
                    format!("unknown argument {other:?} (--rounds, --json, --shape, --listener)").into()
                )
            }
        }
    }
    let rx = socket(GROUP_B, PORT_B)?;
    let tx = UdpSocket::bind(SocketAddrV4::new(Ipv4Addr::UNSPECIFIED, 0))?;
    let me = std::env::current_exe()?;
    // Each child says when it has joined its groups; a child that cannot (a port taken) fails here.
    let spawn = |args: &[String]| -> Result<Child, BoxError> {
        use std::io::BufRead;
        let mut c = Command::new(&me).args(args).stdin(Stdio::null()).stdout(Stdio::piped()).spawn()?;
        let mut line = String::new();
        if let Some(out) = c.stdout.take() {
            std::io::BufReader::new(out).read_line(&mut line)?;
        }
        if line.trim() != "ready" {
            let status = c.wait()?;
            return Err(format!("{} did not start ({status})", args.join(" ")).into());
        }
        Ok(c)
    };
    let mut children: Vec<Child> = Vec::new();
    if listener {
        children.push(spawn(&["--listen".into()])?);
    }
    children.push(match shape {
        None => spawn(&["--pong".into()])?,
        Some((a, b)) => spawn(&["--pong-shaped".into(), format!("{a},{b}")])?,
    });
    let mut buf = [0u8; 64];
    let mut bufs = vec![0u8; FRAME_DATAGRAM * RECV_BATCH];
    let mut rtt_ns: Vec<u64> = Vec::with_capacity(rounds);
    let warmup = 1000;
    let t_all = Instant::now();
    for k in 0..rounds + warmup {
        let msg = (k as u64).to_le_bytes();
        let t0 = Instant::now();
        match shape {
            None => {
                tx.send_to(&[msg.as_slice(), &[0u8; 8]].concat(), SocketAddrV4::new(GROUP_A, PORT_A))?;
                loop {
                    let n = rx.recv(&mut buf)?;
                    if buf.get(..8) == Some(msg.as_slice()) && n == 16 {
                        break;
                    }
                }
            }
            Some((out, back)) => {
                send_round(&tx, SocketAddrV4::new(GROUP_A, PORT_A), k as u64, out)?;
                take_round(&rx, k as u64, back, &mut bufs)?;
            }
        }
        if k >= warmup {
            rtt_ns.push(t0.elapsed().as_nanos() as u64);
        }
    }
    let wall = t_all.elapsed();
    for group in [SocketAddrV4::new(GROUP_A, PORT_A), SocketAddrV4::new(GROUP_B, PORT_B)] {
        let _ = tx.send_to(b"stop", group);
    }
    for mut c in children {
        let status = c.wait()?;
        if !status.success() {
            return Err(
                format!("a child of the ping-pong failed ({status}): the figures are not valid").into()
            );
        }
    }
    rtt_ns.sort_unstable();
    let q = |p: f64| {
        rtt_ns.get(((rtt_ns.len() as f64 - 1.0) * p).round() as usize).copied().unwrap_or(0) as f64 / 1e3
    };
    let mean = rtt_ns.iter().sum::<u64>() as f64 / rtt_ns.len().max(1) as f64 / 1e3;
    let (out_n, back_n) = shape.unwrap_or((1, 1));
    let out = format!(
        "{{\"rounds\": {rounds}, \"shape\": [{out_n}, {back_n}], \"listener\": {listener}, \"rtt_us\": {{\"p50\": {:.2}, \"p90\": {:.2}, \"p99\": {:.2}, \"max\": {:.2}, \"mean\": {mean:.2}}}, \"wall_s\": {:.3}}}",
        q(0.5),
        q(0.9),
        q(0.99),
        q(1.0),
        wall.as_secs_f64()
    );
    println!("{out}");
    if let Some(path) = json {
        std::fs::write(path, format!("{out}\n"))?;
    }
    eprintln!(
        "udp ping-pong {out_n}:{back_n}{}: {rounds} round trips, median {:.1} us, p99 {:.1} us",
        if listener { " + listener" } else { "" },
        q(0.5),
        q(0.99)
    );
    Ok(())
}
