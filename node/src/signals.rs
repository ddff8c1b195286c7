//! SIGTERM and SIGINT: the one stop-signal registration of every evsil
//! process (the node processes, `evsil run`, `evsil replay bus`, `evsil dump`,
//! `evsil tickprobe`).
//!
//! [`install`] puts one handler on both signals. The handler records which
//! signal came first and writes a byte to a self-pipe; nothing else. That one
//! registration serves two forms:
//!
//! * **blocking**, a flag: [`stop_requested`] / [`requested`], polled by the
//!   real-time tick loop once a tick (at most 10 ms late) and by the launcher's
//!   supervision loop, without a runtime or a second thread;
//! * **async**: [`StopSignal::recv`] resolves once a stop was requested (at
//!   once if it already was), for `tokio::select!` in the lockstep loop and in
//!   `evsil dump`. It waits on the self-pipe's read end through tokio's
//!   reactor, so no timer polls the flag.
//!
//! A stop, once requested, stays requested for the life of the process: a
//! signal that arrives before a loop starts waiting is not lost.

use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};
use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};
use std::sync::Once;

/// The first stop signal that arrived (0: none).
static FIRST: AtomicI32 = AtomicI32::new(0);
/// The self-pipe's write end (-1: none); the handler writes one byte per signal.
static PIPE_W: AtomicI32 = AtomicI32::new(-1);
/// The self-pipe's read end (-1: none); never read, only waited on.
static PIPE_R: AtomicI32 = AtomicI32::new(-1);
static INSTALL: Once = Once::new();
/// A second stop signal ends the process at once ([`second_signal_forces`]).
static FORCE: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(sig: libc::c_int) {
    let first = FIRST.compare_exchange(0, sig, Ordering::SeqCst, Ordering::SeqCst).is_ok();
    if !first && FORCE.load(Ordering::SeqCst) {
        // SAFETY: signal(2) and raise(2) are async-signal-safe: the default
        // action of the signal (termination) now happens, as without a handler.
        unsafe {
            libc::signal(sig, libc::SIG_DFL);
            libc::raise(sig);
        }
    }
    let fd = PIPE_W.load(Ordering::SeqCst);
    if fd >= 0 {
        // SAFETY: errno is thread-local and __errno_location is async-signal-safe;
        // write(2) is async-signal-safe, the pipe is non-blocking (a full pipe
        // drops the byte, which is fine: its read end is readable already), and
        // errno is restored so the interrupted code sees its own.
        unsafe {
            let errno = libc::__errno_location();
            let saved = *errno;
            let byte = 1u8;
            libc::write(fd, std::ptr::addr_of!(byte).cast(), 1);
            *errno = saved;
        }
    }
}

/// Installs the handler on SIGTERM and SIGINT (idempotent, any thread).
pub fn install() {
    INSTALL.call_once(|| {
        let mut fds = [-1 as libc::c_int; 2];
        // SAFETY: pipe2 writes two file descriptors into the array it is given.
        let ok = unsafe { libc::pipe2(fds.as_mut_ptr(), libc::O_NONBLOCK | libc::O_CLOEXEC) } == 0;
        if ok {
            PIPE_R.store(fds[0], Ordering::SeqCst);
            PIPE_W.store(fds[1], Ordering::SeqCst);
        } else {
            tracing::warn!(
                "cannot create the stop signal's pipe ({}): only the polled form works",
                std::io::Error::last_os_error()
            );
        }
        for sig in [libc::SIGTERM, libc::SIGINT] {
            // SAFETY: a zeroed sigaction is a valid value to fill in; the handler
            // only touches atomics and calls write(2) (async-signal-safe), and
            // SA_RESTART keeps blocking calls elsewhere from failing with EINTR.
            unsafe {
                let mut sa: libc::sigaction = std::mem::zeroed();
                sa.sa_sigaction = on_signal as *const () as libc::sighandler_t;
                sa.sa_flags = libc::SA_RESTART;
                libc::sigemptyset(&mut sa.sa_mask);
                if libc::sigaction(sig, &sa, std::ptr::null_mut()) != 0 {
                    tracing::warn!(
                        signal = name(sig),
                        "cannot handle the stop signal: {}",
                        std::io::Error::last_os_error()
                    );
                }
            }
        }
    });
}

/// From now on a second stop signal ends the process at once, by the
/// signal's default action: the first asks for a clean stop, the second is
/// the user's "now" (Ctrl-C again while a long run's results are written).
/// For a command a person waits on (`evsil`), not for the node processes,
/// which the launcher stops with SIGTERM after the terminal's SIGINT and
/// which must still write their reports then.
pub fn second_signal_forces() {
    FORCE.store(true, Ordering::SeqCst);
}

/// True once SIGTERM or SIGINT arrived (after [`install`]).
pub fn stop_requested() -> bool {
    FIRST.load(Ordering::SeqCst) != 0
}

/// The first stop signal that arrived (`libc::SIGTERM` or `libc::SIGINT`), if any.
pub fn requested() -> Option<i32> {
    match FIRST.load(Ordering::SeqCst) {
        0 => None,
        s => Some(s),
    }
}

/// "SIGTERM", "SIGINT" (or "signal" for another number).
pub fn name(sig: i32) -> &'static str {
    match sig {
        libc::SIGTERM => "SIGTERM",
        libc::SIGINT => "SIGINT",
        _ => "signal",
    }
}

/// The async form: resolves once SIGTERM or SIGINT arrived. Each instance
/// watches its own duplicate of the self-pipe's read end, so any number may
/// exist (in any number of runtimes).
pub struct StopSignal {
    fd: tokio::io::unix::AsyncFd<OwnedFd>,
}

impl StopSignal {
    /// Installs the handler if needed and registers with the current tokio
    /// runtime (call it inside one, with IO enabled).
    pub fn new() -> std::io::Result<Self> {
        install();
        let r: RawFd = PIPE_R.load(Ordering::SeqCst);
        if r < 0 {
            return Err(std::io::Error::other("the stop signal's pipe could not be created"));
        }
        // SAFETY: fcntl(F_DUPFD_CLOEXEC) on the pipe's read end, which stays open for
        // the life of the process; the new descriptor is ours alone.
        let dup = unsafe { libc::fcntl(r, libc::F_DUPFD_CLOEXEC, 0) };
        if dup < 0 {
            return Err(std::io::Error::last_os_error());
        }
        // SAFETY: `dup` is a fresh, valid descriptor that nothing else owns.
        let owned = unsafe { OwnedFd::from_raw_fd(dup) };
        // SAFETY: `owned` is a valid open descriptor that the AsyncFd owns from here
        // on and closes when dropped; OwnedFd::as_raw_fd always returns that same one.
        let fd = unsafe {
            tokio::io::unix::AsyncFd::register_with_interest(owned, tokio::io::Interest::READABLE)
        }?;
        Ok(Self { fd })
    }

    /// The first stop signal, once one arrived (at once if one already did).
    pub async fn recv(&mut self) -> i32 {
        loop {
            if let Some(sig) = requested() {
                return sig;
            }
            match self.fd.readable().await {
                // The pipe is never drained: once readable it stays so, and the
                // flag was set before the byte was written.
                Ok(mut guard) => {
                    if let Some(sig) = requested() {
                        return sig;
                    }
                    guard.clear_ready();
                }
                Err(e) => {
                    tracing::warn!("waiting for a stop signal failed: {e}");
                    std::future::pending::<()>().await;
                }
            }
        }
    }

    /// The descriptor watched (for diagnostics).
    pub fn raw_fd(&self) -> RawFd {
        self.fd.get_ref().as_raw_fd()
    }
}
