//! The socket calls std and tokio do not offer: `recvmsg` and `recvmmsg`
//! with the source address and the `SO_TIMESTAMPNS` receive time,
//! `sendmmsg`, and a few socket options.

use std::io;
use std::mem::{size_of, zeroed};
use std::net::{Ipv4Addr, SocketAddrV4};
use std::os::fd::RawFd;

/// One received datagram.
#[derive(Debug, Clone, Copy)]
pub struct Received {
    /// Bytes in the datagram (may exceed the buffer: see `truncated`).
    pub len: usize,
    /// The datagram did not fit the buffer.
    pub truncated: bool,
    /// Sender, if IPv4.
    pub source: Option<SocketAddrV4>,
    /// Kernel receive time, nanoseconds since the epoch (`SO_TIMESTAMPNS`).
    pub kernel_time_ns: Option<u64>,
}

/// Control buffer for one `SCM_TIMESTAMPNS` (a `timespec`) with room to spare;
/// 8-byte aligned as `cmsghdr` requires.
#[repr(C, align(8))]
struct Ctrl([u8; 64]);

/// Enables `SO_TIMESTAMPNS` (receive times in a control message).
pub fn enable_timestamps(fd: RawFd) -> io::Result<()> {
    set_int(fd, libc::SOL_SOCKET, libc::SO_TIMESTAMPNS, 1)
}

/// Attaches a classic BPF filter that drops, in the kernel, the datagrams
/// sent from `own` (this process's send socket, looped back by multicast):
/// they never wake the receiver. The program reads the IPv4 source address
/// and the UDP source port from the network header (`SKF_NET_OFF`), so it
/// does not depend on where the socket layer has put its data pointer.
pub fn drop_own_datagrams(fd: RawFd, own: SocketAddrV4) -> io::Result<()> {
    const NET: u32 = libc::SKF_NET_OFF as u32;
    let ld_w_abs = (libc::BPF_LD | libc::BPF_W | libc::BPF_ABS) as u16;
    let ldx_msh = (libc::BPF_LDX | libc::BPF_B | libc::BPF_MSH) as u16;
    let ld_h_ind = (libc::BPF_LD | libc::BPF_H | libc::BPF_IND) as u16;
    let jeq = (libc::BPF_JMP | libc::BPF_JEQ | libc::BPF_K) as u16;
    let ret = (libc::BPF_RET | libc::BPF_K) as u16;
    let op = |code: u16, k: u32, jt: u8, jf: u8| libc::sock_filter { code, jt, jf, k };
    let mut prog = [
        op(ld_w_abs, NET + 12, 0, 0),         // A = IPv4 source address
        op(jeq, u32::from(*own.ip()), 0, 4),  // not ours: accept
        op(ldx_msh, NET, 0, 0),               // X = IPv4 header length
        op(ld_h_ind, NET, 0, 0),              // A = UDP source port
        op(jeq, u32::from(own.port()), 0, 1), // ours: drop, else accept
        op(ret, 0, 0, 0),                     // drop
        op(ret, u32::MAX, 0, 0),              // accept the whole datagram
    ];
    let fprog = libc::sock_fprog { len: prog.len() as u16, filter: prog.as_mut_ptr() };
    // SAFETY: fprog points at `prog`, alive for the call; the kernel copies it.
    let r = unsafe {
        libc::setsockopt(
            fd,
            libc::SOL_SOCKET,
            libc::SO_ATTACH_FILTER,
            (&fprog as *const libc::sock_fprog).cast(),
            size_of::<libc::sock_fprog>() as libc::socklen_t,
        )
    };
    if r == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

/// Sets an integer socket option.
pub fn set_int(fd: RawFd, level: libc::c_int, name: libc::c_int, value: libc::c_int) -> io::Result<()> {
    // SAFETY: the option value is a live c_int of the size passed.
    let r = unsafe {
        libc::setsockopt(
            fd,
            level,
            name,
            (&value as *const libc::c_int).cast(),
            size_of::<libc::c_int>() as libc::socklen_t,
        )
    };
    if r == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

/// Reads an integer socket option.
pub fn get_int(fd: RawFd, level: libc::c_int, name: libc::c_int) -> io::Result<libc::c_int> {
    let mut value: libc::c_int = 0;
    let mut len = size_of::<libc::c_int>() as libc::socklen_t;
    // SAFETY: value and len are live and len gives value's size.
    let r = unsafe { libc::getsockopt(fd, level, name, (&mut value as *mut libc::c_int).cast(), &mut len) };
    if r == 0 {
        Ok(value)
    } else {
        Err(io::Error::last_os_error())
    }
}

/// Asks for a receive buffer of `bytes`: `SO_RCVBUFFORCE` (root may exceed
/// `net.core.rmem_max`), else `SO_RCVBUF` (capped by the kernel). Returns the
/// size the kernel reports (it doubles the request for its bookkeeping).
pub fn grow_recv_buffer(fd: RawFd, bytes: usize) -> io::Result<usize> {
    let want = libc::c_int::try_from(bytes).unwrap_or(libc::c_int::MAX);
    if set_int(fd, libc::SOL_SOCKET, libc::SO_RCVBUFFORCE, want).is_err() {
        set_int(fd, libc::SOL_SOCKET, libc::SO_RCVBUF, want)?;
    }
    Ok(get_int(fd, libc::SOL_SOCKET, libc::SO_RCVBUF)?.max(0) as usize)
}

fn sockaddr_in(addr: SocketAddrV4) -> libc::sockaddr_in {
    // SAFETY: sockaddr_in is plain old data; all-zero is a valid value.
    let mut sa: libc::sockaddr_in = unsafe { zeroed() };
    sa.sin_family = libc::AF_INET as libc::sa_family_t;
    sa.sin_port = addr.port().to_be();
    sa.sin_addr = libc::in_addr { s_addr: u32::from(*addr.ip()).to_be() };
    sa
}

/// What the kernel wrote into one message header: length, flags, source and
/// the `SCM_TIMESTAMPNS` control message.
///
/// # Safety
/// `msg` must have been filled in by `recvmsg`/`recvmmsg`, with `msg_name`
/// pointing at `src` and `msg_control` at a live control buffer.
unsafe fn parsed(msg: &libc::msghdr, src: &libc::sockaddr_in, n: usize, cap: usize) -> Received {
    let source = (msg.msg_namelen as usize >= size_of::<libc::sockaddr_in>()
        && src.sin_family == libc::AF_INET as libc::sa_family_t)
        .then(|| {
            SocketAddrV4::new(Ipv4Addr::from(u32::from_be(src.sin_addr.s_addr)), u16::from_be(src.sin_port))
        });
    let mut kernel_time_ns = None;
    if msg.msg_flags & libc::MSG_CTRUNC == 0 {
        // SAFETY: msg was filled in by the kernel (caller's contract);
        // CMSG_FIRSTHDR/NXTHDR stay within msg_controllen, and the payload is
        // read unaligned after a length check.
        unsafe {
            let mut c = libc::CMSG_FIRSTHDR(msg);
            while !c.is_null() {
                let need = libc::CMSG_LEN(size_of::<libc::timespec>() as u32) as usize;
                if (*c).cmsg_level == libc::SOL_SOCKET
                    && (*c).cmsg_type == libc::SCM_TIMESTAMPNS
                    && (*c).cmsg_len as usize >= need
                {
                    let ts: libc::timespec = std::ptr::read_unaligned(libc::CMSG_DATA(c).cast());
                    if ts.tv_sec >= 0 && (0..1_000_000_000).contains(&ts.tv_nsec) {
                        kernel_time_ns = Some(ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64);
                    }
                }
                c = libc::CMSG_NXTHDR(msg, c);
            }
        }
    }
    Received { len: n, truncated: msg.msg_flags & libc::MSG_TRUNC != 0 || n > cap, source, kernel_time_ns }
}

/// Receives one datagram without blocking (the socket must be non-blocking,
/// or `MSG_DONTWAIT` does it): `WouldBlock` when none is queued.
pub fn recv(fd: RawFd, buf: &mut [u8]) -> io::Result<Received> {
    // SAFETY: zeroed sockaddr_in, msghdr and control buffer are valid values.
    let mut src: libc::sockaddr_in = unsafe { zeroed() };
    let mut ctrl = Ctrl([0; 64]);
    let mut iov = libc::iovec { iov_base: buf.as_mut_ptr().cast(), iov_len: buf.len() };
    // SAFETY: see above.
    let mut msg: libc::msghdr = unsafe { zeroed() };
    msg.msg_name = (&mut src as *mut libc::sockaddr_in).cast();
    msg.msg_namelen = size_of::<libc::sockaddr_in>() as libc::socklen_t;
    msg.msg_iov = &mut iov;
    msg.msg_iovlen = 1;
    msg.msg_control = ctrl.0.as_mut_ptr().cast();
    msg.msg_controllen = ctrl.0.len() as _;
    // SAFETY: every pointer in msg refers to a live local of the stated size
    // for the duration of the call; the kernel writes within those sizes.
    let n = unsafe { libc::recvmsg(fd, &mut msg, libc::MSG_DONTWAIT | libc::MSG_TRUNC) };
    if n < 0 {
        return Err(io::Error::last_os_error());
    }
    // SAFETY: msg was just filled in by recvmsg, pointing at src and ctrl.
    Ok(unsafe { parsed(&msg, &src, n as usize, buf.len()) })
}

/// Datagrams [`recv_many`] takes in one system call at most.
pub const RECV_BATCH: usize = 32;

/// Receives up to [`RECV_BATCH`] queued datagrams with one `recvmmsg`,
/// without blocking: datagram `i` goes to the `i`-th `slot`-byte chunk of
/// `bufs`, its description to `out[i]`. Returns how many arrived;
/// `WouldBlock` when none is queued.
pub fn recv_many(
    fd: RawFd,
    bufs: &mut [u8],
    slot: usize,
    out: &mut [Received; RECV_BATCH],
) -> io::Result<usize> {
    let n = bufs.len().checked_div(slot).unwrap_or(0).min(RECV_BATCH);
    if n == 0 {
        return Ok(0);
    }
    // SAFETY: zeroed sockaddr_in, iovec, mmsghdr and control buffers are valid values.
    let mut srcs: [libc::sockaddr_in; RECV_BATCH] = unsafe { zeroed() };
    let mut ctrls: [Ctrl; RECV_BATCH] = std::array::from_fn(|_| Ctrl([0; 64]));
    // SAFETY: as above.
    let mut iovs: [libc::iovec; RECV_BATCH] = unsafe { zeroed() };
    // SAFETY: as above.
    let mut hdrs: [libc::mmsghdr; RECV_BATCH] = unsafe { zeroed() };
    for (i, chunk) in bufs.chunks_exact_mut(slot).take(n).enumerate() {
        let (Some(iov), Some(h), Some(src), Some(ctrl)) =
            (iovs.get_mut(i), hdrs.get_mut(i), srcs.get_mut(i), ctrls.get_mut(i))
        else {
            break;
        };
        *iov = libc::iovec { iov_base: chunk.as_mut_ptr().cast(), iov_len: chunk.len() };
        h.msg_hdr.msg_name = (src as *mut libc::sockaddr_in).cast();
        h.msg_hdr.msg_namelen = size_of::<libc::sockaddr_in>() as libc::socklen_t;
        h.msg_hdr.msg_iov = iov;
        h.msg_hdr.msg_iovlen = 1;
        h.msg_hdr.msg_control = ctrl.0.as_mut_ptr().cast();
        h.msg_hdr.msg_controllen = ctrl.0.len() as _;
    }
    // SAFETY: the first n headers point at live locals (source, iovec,
    // control buffer) and at disjoint chunks of `bufs`, all of the stated
    // sizes, for the duration of the call; the kernel writes within them.
    let got = unsafe {
        libc::recvmmsg(fd, hdrs.as_mut_ptr(), n as libc::c_uint, libc::MSG_DONTWAIT, std::ptr::null_mut())
    };
    if got < 0 {
        return Err(io::Error::last_os_error());
    }
    let got = (got as usize).min(n);
    for (i, (h, src)) in hdrs.iter().zip(srcs.iter()).take(got).enumerate() {
        if let Some(o) = out.get_mut(i) {
            // SAFETY: header i was filled in by recvmmsg, pointing at srcs[i] and ctrls[i].
            *o = unsafe { parsed(&h.msg_hdr, src, h.msg_len as usize, slot) };
        }
    }
    Ok(got)
}

/// Datagrams [`send_many`] hands the kernel per `sendmmsg` call.
const SEND_BATCH: usize = 64;

/// Sends each of `datagrams` to `dest` (or where the socket is bound or
/// connected: a raw CAN socket's interface) with as few system calls as the
/// kernel allows (`sendmmsg`), never blocking, without allocating (the
/// headers live on the stack, [`SEND_BATCH`] at a time). Returns how many went
/// out; stops at the first error, which it returns only if nothing at all was
/// sent.
pub fn send_many<'a>(
    fd: RawFd,
    dest: Option<SocketAddrV4>,
    datagrams: impl Iterator<Item = &'a [u8]>,
) -> io::Result<usize> {
    let mut sa = dest.map(sockaddr_in);
    let mut datagrams = datagrams.peekable();
    let mut done = 0usize;
    while datagrams.peek().is_some() {
        // SAFETY: zeroed iovec and mmsghdr are valid values; pointers are set below.
        let mut iovs: [libc::iovec; SEND_BATCH] = unsafe { zeroed() };
        // SAFETY: as above.
        let mut hdrs: [libc::mmsghdr; SEND_BATCH] = unsafe { zeroed() };
        let mut n = 0usize;
        for (iov, d) in iovs.iter_mut().zip(datagrams.by_ref()) {
            *iov = libc::iovec { iov_base: d.as_ptr() as *mut _, iov_len: d.len() };
            n += 1;
        }
        for (h, iov) in hdrs.iter_mut().zip(iovs.iter_mut()).take(n) {
            if let Some(sa) = sa.as_mut() {
                h.msg_hdr.msg_name = (sa as *mut libc::sockaddr_in).cast();
                h.msg_hdr.msg_namelen = size_of::<libc::sockaddr_in>() as libc::socklen_t;
            }
            h.msg_hdr.msg_iov = iov;
            h.msg_hdr.msg_iovlen = 1;
        }
        let mut sent = 0usize;
        while sent < n {
            let rest = hdrs.get_mut(sent..n).unwrap_or(&mut []);
            // SAFETY: the headers point at sa (or at no address), the iovecs and the datagrams, all
            // alive for the call; the kernel only reads them (and writes msg_len).
            let r = unsafe {
                libc::sendmmsg(fd, rest.as_mut_ptr(), rest.len() as libc::c_uint, libc::MSG_DONTWAIT)
            };
            if r < 0 {
                let e = io::Error::last_os_error();
                if e.kind() == io::ErrorKind::Interrupted {
                    continue;
                }
                return if done + sent == 0 { Err(e) } else { Ok(done + sent) };
            }
            if r == 0 {
                return Ok(done + sent);
            }
            sent += r as usize;
        }
        done += sent;
    }
    Ok(done)
}
