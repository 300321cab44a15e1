//! A shutdown flag for the roles of one process: set once (Ctrl-C, the end of the run, a test),
//! observed by every loop, with a wait that wakes as soon as it is set.

use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

/// A cloneable flag; every clone sees the same state.
#[derive(Debug, Clone, Default)]
pub struct Shutdown(Arc<(Mutex<bool>, Condvar)>);

impl Shutdown {
    /// A flag that is not set.
    pub fn new() -> Self {
        Self::default()
    }

    /// Set the flag and wake every waiter.
    pub fn trigger(&self) {
        let (lock, cv) = &*self.0;
        *lock.lock().unwrap_or_else(|e| e.into_inner()) = true;
        cv.notify_all();
    }

    /// Whether the flag is set.
    pub fn is_triggered(&self) -> bool {
        *self.0 .0.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Sleep up to `d`, returning early (with `true`) once the flag is set.
    pub fn wait_timeout(&self, d: Duration) -> bool {
        let (lock, cv) = &*self.0;
        let guard = lock.lock().unwrap_or_else(|e| e.into_inner());
        if *guard {
            return true;
        }
        let (guard, _) = cv.wait_timeout(guard, d).unwrap_or_else(|e| e.into_inner());
        *guard
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_trigger_wakes_a_waiter_at_once() {
        let s = Shutdown::new();
        let t = s.clone();
        let waiter = std::thread::spawn(move || {
            let t0 = std::time::Instant::now();
            assert!(t.wait_timeout(Duration::from_secs(30)));
            t0.elapsed()
        });
        std::thread::sleep(Duration::from_millis(20));
        assert!(!s.is_triggered());
        s.trigger();
        assert!(waiter.join().unwrap() < Duration::from_secs(5));
        assert!(s.wait_timeout(Duration::from_secs(30)), "stays set");
    }
}
