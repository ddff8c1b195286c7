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

use std::net::{Ipv4Addr, SocketAddrV4, UdpSocket};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

type BoxError = Box<dyn std::error::Error>;

const GROUP_A: Ipv4Addr = Ipv4Addr::new(239, 74, 171, 1);
const GROUP_B: Ipv4Addr = Ipv4Addr::new(239, 74, 171, 2);
const PORT_A: u16 = 53911;
const PORT_B: u16 = 53912;

fn only_loopback() -> bool {
    match std::fs::read_dir("/sys/class/net") {
        // sysfs may show the host's interfaces inside a namespace: ask the kernel instead.
        Ok(_) => std::fs::read_to_string("/proc/net/dev")
            .map(|t| t.lines().skip(2).filter_map(|l| l.split(':').next()).all(|n| n.trim() == "lo"))
            .unwrap_or(false),
        Err(_) => false,
    }
}

fn socket(group: Ipv4Addr, port: u16) -> Result<UdpSocket, BoxError> {
    let s = UdpSocket::bind(SocketAddrV4::new(Ipv4Addr::UNSPECIFIED, port))?;
    s.join_multicast_v4(&group, &Ipv4Addr::UNSPECIFIED)?;
    s.set_multicast_loop_v4(true)?;
    s.set_read_timeout(Some(Duration::from_secs(5)))?;
    Ok(s)
}

fn pong() -> Result<(), BoxError> {
    let rx = socket(GROUP_A, PORT_A)?;
    let tx = UdpSocket::bind(SocketAddrV4::new(Ipv4Addr::UNSPECIFIED, 0))?;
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

fn main() -> Result<(), BoxError> {
    let args: Vec<String> = std::env::args().skip(1).filter(|a| a != "--bench").collect();
    if args.first().map(String::as_str) == Some("--pong") {
        return pong();
    }
    if !only_loopback() {
        return Err("refusing: run inside scripts/netns-run (multicast must not reach a real network)".into());
    }
    let mut rounds = 20_000usize;
    let mut json: Option<String> = None;
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--rounds" => rounds = it.next().ok_or("--rounds N")?.parse()?,
            "--json" => json = Some(it.next().ok_or("--json OUT")?.clone()),
            other => return Err(format!("unknown argument {other:?} (--rounds, --json)").into()),
        }
    }
    let rx = socket(GROUP_B, PORT_B)?;
    let tx = UdpSocket::bind(SocketAddrV4::new(Ipv4Addr::UNSPECIFIED, 0))?;
    let mut child = Command::new(std::env::current_exe()?).arg("--pong").stdin(Stdio::null()).spawn()?;
    std::thread::sleep(Duration::from_millis(200));
    let mut buf = [0u8; 64];
    let mut rtt_ns: Vec<u64> = Vec::with_capacity(rounds);
    let warmup = 1000;
    let t_all = Instant::now();
    for k in 0..rounds + warmup {
        let msg = (k as u64).to_le_bytes();
        let t0 = Instant::now();
        tx.send_to(&[msg.as_slice(), &[0u8; 8]].concat(), SocketAddrV4::new(GROUP_A, PORT_A))?;
        loop {
            let n = rx.recv(&mut buf)?;
            if buf.get(..8) == Some(msg.as_slice()) && n == 16 {
                break;
            }
        }
        if k >= warmup {
            rtt_ns.push(t0.elapsed().as_nanos() as u64);
        }
    }
    let wall = t_all.elapsed();
    let _ = tx.send_to(b"stop", SocketAddrV4::new(GROUP_A, PORT_A));
    let _ = child.wait();
    rtt_ns.sort_unstable();
    let q = |p: f64| {
        rtt_ns.get(((rtt_ns.len() as f64 - 1.0) * p).round() as usize).copied().unwrap_or(0) as f64 / 1e3
    };
    let mean = rtt_ns.iter().sum::<u64>() as f64 / rtt_ns.len().max(1) as f64 / 1e3;
    let out = format!(
        "{{\"rounds\": {rounds}, \"rtt_us\": {{\"p50\": {:.2}, \"p90\": {:.2}, \"p99\": {:.2}, \"max\": {:.2}, \"mean\": {mean:.2}}}, \"wall_s\": {:.3}}}",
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
    eprintln!("udp ping-pong: {rounds} round trips, median {:.1} us, p99 {:.1} us", q(0.5), q(0.99));
    Ok(())
}
