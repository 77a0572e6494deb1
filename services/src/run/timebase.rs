//! The clock the service shells stamp messages with (`Stamp::t_ns`). It lives here, not in
//! `common`: the stages stay clock-free and a run's result never depends on a time.

/// A source of nanosecond timestamps, comparable between the processes of one machine.
pub trait Clock {
    /// Nanoseconds since an arbitrary, fixed origin shared by every process of the machine.
    fn now_ns(&self) -> u64;
}

/// `CLOCK_MONOTONIC`: one time base for all processes of a machine (unlike `Instant`, whose
/// raw value is not exposed), unaffected by wall-clock changes.
#[derive(Clone, Copy, Debug, Default)]
pub struct MonotonicClock;

impl Clock for MonotonicClock {
    fn now_ns(&self) -> u64 {
        monotonic_ns()
    }
}

/// `CLOCK_MONOTONIC` in nanoseconds.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC is always supported on Linux,
    // so the call cannot fail.
    unsafe {
        libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts);
    }
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// A clock that advances by a fixed step on every reading (for tests of timing code).
#[derive(Debug, Default)]
pub struct StepClock {
    now: std::cell::Cell<u64>,
    step: u64,
}

impl StepClock {
    /// A clock that reads `start`, then `start + step`, `start + 2 step`, ...
    pub fn new(start: u64, step: u64) -> Self {
        StepClock {
            now: std::cell::Cell::new(start),
            step,
        }
    }
}

impl Clock for StepClock {
    fn now_ns(&self) -> u64 {
        let t = self.now.get();
        self.now.set(t + self.step);
        t
    }
}

impl<C: Clock + ?Sized> Clock for std::rc::Rc<C> {
    fn now_ns(&self) -> u64 {
        (**self).now_ns()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_clock_never_goes_back_and_tracks_instant() {
        let clock = MonotonicClock;
        let start = std::time::Instant::now();
        let a = clock.now_ns();
        std::thread::sleep(std::time::Duration::from_millis(2));
        let b = clock.now_ns();
        let elapsed = start.elapsed().as_nanos() as u64;
        assert!(b > a);
        assert!(b - a >= 2_000_000, "{}", b - a);
        // Both read CLOCK_MONOTONIC: the clock cannot advance more than Instant did around it.
        assert!(b - a <= elapsed + 1_000, "{} > {elapsed}", b - a);
    }

    #[test]
    fn step_clock_advances_by_its_step() {
        let c = StepClock::new(10, 5);
        assert_eq!([c.now_ns(), c.now_ns(), c.now_ns()], [10, 15, 20]);
    }
}
