//! The one stop-signal registration (`evsil_node::signals`): a SIGTERM sets
//! the flag and wakes every async waiter, earlier and later ones. A test binary
//! of its own, since the signal stays requested for the rest of the process.

use evsil_node::signals::{self, StopSignal};
use std::time::Duration;

type TestResult = Result<(), Box<dyn std::error::Error>>;

#[test]
fn a_signal_sets_the_flag_and_wakes_every_async_waiter() -> TestResult {
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    let got = rt.block_on(async {
        let mut a = StopSignal::new()?;
        let mut b = StopSignal::new()?;
        assert_ne!(a.raw_fd(), b.raw_fd());
        assert!(!signals::stop_requested());
        // Nothing yet: the wait times out.
        assert!(tokio::time::timeout(Duration::from_millis(50), a.recv()).await.is_err());
        // SAFETY: raise(3) sends SIGTERM to this thread; StopSignal::new installed the handler.
        unsafe {
            libc::raise(libc::SIGTERM);
        }
        let first = tokio::time::timeout(Duration::from_secs(5), a.recv()).await?;
        let second = tokio::time::timeout(Duration::from_secs(5), b.recv()).await?;
        // A waiter made after the signal sees it at once: the stop stays requested.
        let mut c = StopSignal::new()?;
        let late = tokio::time::timeout(Duration::from_secs(5), c.recv()).await?;
        // And again, from the same waiter.
        let again = tokio::time::timeout(Duration::from_secs(5), a.recv()).await?;
        Ok::<_, Box<dyn std::error::Error>>([first, second, late, again])
    })?;
    assert_eq!(got, [libc::SIGTERM; 4]);
    assert!(signals::stop_requested());
    assert_eq!(signals::requested(), Some(libc::SIGTERM));
    // A later SIGINT does not change which signal stopped the process.
    // SAFETY: as above.
    unsafe {
        libc::raise(libc::SIGINT);
    }
    assert_eq!(signals::requested(), Some(libc::SIGTERM));
    assert_eq!((signals::name(libc::SIGTERM), signals::name(libc::SIGINT)), ("SIGTERM", "SIGINT"));
    Ok(())
}
