//! Per-cycle timing of a service shell: the receive time of each input and the publish time of
//! each output, from which a service knows its hop latency (receive minus the input's `t_ns`)
//! and its stage time (publish minus receive). On request (`IMSL_TIMING=1` in the environment
//! of `imsl run` or `imsl node`) every cycle is also appended as a row to
//! `<run dir>/timing-<service>.csv`; otherwise nothing is written. Also the order statistics
//! (median, p99) the latency bench and `imsl latency` print.

use crate::run::timebase::Clock;
use imsl_common::msg::Stamp;
use std::cell::{Cell, RefCell};
use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

/// The environment variable that turns the per-cycle timing log on (`1`).
pub const TIMING_ENV: &str = "IMSL_TIMING";
/// Header row of a timing log.
pub const TIMING_HEADER: &str = "k_in,sent_ns,recv_ns,k_out,publish_ns";

/// Why a timing log could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum TimingError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}, line {line}: expected {TIMING_HEADER} as five integers, found {found:?}")]
    Row {
        path: PathBuf,
        line: usize,
        found: String,
    },
}

/// One cycle of one service: its input, when it arrived, and the output it led to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CycleTiming {
    /// Cycle of the input message.
    pub k_in: u64,
    /// The input's `t_ns`: when its publisher sent it.
    pub sent_ns: u64,
    /// When this service received the input.
    pub recv_ns: u64,
    /// Cycle of the output message.
    pub k_out: u64,
    /// When this service published the output (its `t_ns`).
    pub publish_ns: u64,
}

impl CycleTiming {
    /// Publish-to-receive latency of the input hop (0 if the clocks disagree).
    pub fn hop_ns(&self) -> u64 {
        self.recv_ns.saturating_sub(self.sent_ns)
    }

    /// Receive-to-publish time of this service's stage.
    pub fn stage_ns(&self) -> u64 {
        self.publish_ns.saturating_sub(self.recv_ns)
    }
}

/// An append-only CSV of [`CycleTiming`] rows.
pub struct TimingLog {
    path: PathBuf,
    out: BufWriter<File>,
}

impl TimingLog {
    /// The log file of `service` in run folder `dir`.
    pub fn path(dir: &Path, service: &str) -> PathBuf {
        dir.join(format!("timing-{service}.csv"))
    }

    /// Opens (appending: a restarted service continues the file) the log of `service` in `dir`.
    pub fn open(dir: &Path, service: &str) -> Result<TimingLog, TimingError> {
        let path = Self::path(dir, service);
        let io = |source| TimingError::Io {
            path: path.clone(),
            source,
        };
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(io)?;
        let empty = file.metadata().map_err(io)?.len() == 0;
        let mut out = BufWriter::new(file);
        if empty {
            writeln!(out, "{TIMING_HEADER}").map_err(io)?;
        }
        Ok(TimingLog { path, out })
    }

    /// The log of `service` in `dir` if [`TIMING_ENV`] asks for one.
    pub fn from_env(dir: &Path, service: &str) -> Result<Option<TimingLog>, TimingError> {
        match std::env::var_os(TIMING_ENV) {
            Some(v) if v == "1" => Self::open(dir, service).map(Some),
            _ => Ok(None),
        }
    }

    fn write(&mut self, c: &CycleTiming) -> Result<(), TimingError> {
        writeln!(
            self.out,
            "{},{},{},{},{}",
            c.k_in, c.sent_ns, c.recv_ns, c.k_out, c.publish_ns
        )
        .map_err(|source| TimingError::Io {
            path: self.path.clone(),
            source,
        })
    }
}

impl Drop for TimingLog {
    fn drop(&mut self) {
        let _ = self.out.flush();
    }
}

/// Reads a timing log written by [`TimingLog`].
pub fn read_timing(path: &Path) -> Result<Vec<CycleTiming>, TimingError> {
    let file = File::open(path).map_err(|source| TimingError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut rows = Vec::new();
    for (i, line) in BufReader::new(file).lines().enumerate() {
        let line = line.map_err(|source| TimingError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        if i == 0 && line == TIMING_HEADER {
            continue;
        }
        let v: Vec<u64> = line.split(',').filter_map(|f| f.parse().ok()).collect();
        let [k_in, sent_ns, recv_ns, k_out, publish_ns] = v[..] else {
            return Err(TimingError::Row {
                path: path.to_path_buf(),
                line: i + 1,
                found: line,
            });
        };
        rows.push(CycleTiming {
            k_in,
            sent_ns,
            recv_ns,
            k_out,
            publish_ns,
        });
    }
    Ok(rows)
}

/// The timing of one service: shared by its receiving and publishing ports.
pub struct Timing {
    clock: Box<dyn Clock>,
    /// The input received since the last publish: (k, its t_ns, receive time).
    input: Cell<Option<(u64, u64, u64)>>,
    last: Cell<Option<CycleTiming>>,
    /// The cycle of the last output sent (a resend too).
    last_k: Cell<Option<u64>>,
    log: Option<RefCell<TimingLog>>,
    log_failed: Cell<bool>,
}

impl Timing {
    /// Timing on `clock`, logging every cycle to `log` if given.
    pub fn new(clock: Box<dyn Clock>, log: Option<TimingLog>) -> Self {
        Timing {
            clock,
            input: Cell::new(None),
            last: Cell::new(None),
            last_k: Cell::new(None),
            log: log.map(RefCell::new),
            log_failed: Cell::new(false),
        }
    }

    /// The clock's reading now.
    pub fn now_ns(&self) -> u64 {
        self.clock.now_ns()
    }

    /// Records that the input with `stamp` has just been received.
    pub fn received(&self, stamp: &Stamp) {
        let now = self.clock.now_ns();
        self.input.set(Some((stamp.k, stamp.t_ns, now)));
    }

    /// Stamps an output about to be sent with the time now; returns that time.
    pub fn stamp(&self, stamp: &mut Stamp) -> u64 {
        let now = self.clock.now_ns();
        stamp.t_ns = now;
        now
    }

    /// Records that the output of cycle `k` stamped at `publish_ns` was sent: completes the
    /// cycle of the pending input, if any (a resend after a restart has none). A log that
    /// cannot be written is reported once and then left alone: timing never stops a service.
    pub fn published(&self, k: u64, publish_ns: u64) {
        self.last_k.set(Some(k));
        let Some((k_in, sent_ns, recv_ns)) = self.input.take() else {
            return;
        };
        let cycle = CycleTiming {
            k_in,
            sent_ns,
            recv_ns,
            k_out: k,
            publish_ns,
        };
        self.last.set(Some(cycle));
        if let Some(log) = &self.log
            && !self.log_failed.get()
            && let Err(e) = log.borrow_mut().write(&cycle)
        {
            eprintln!("imsl: timing log disabled: {e}");
            self.log_failed.set(true);
        }
    }

    /// The last completed cycle.
    pub fn last(&self) -> Option<CycleTiming> {
        self.last.get()
    }

    /// The cycle of the last output sent, if any.
    pub fn last_published(&self) -> Option<u64> {
        self.last_k.get()
    }
}

/// Median and 99th percentile of a set of durations.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Spread {
    pub n: usize,
    pub median_ns: u64,
    pub p99_ns: u64,
}

impl Spread {
    /// The spread of `values` (nearest rank), or `None` if there are none.
    pub fn of(values: &[u64]) -> Option<Spread> {
        if values.is_empty() {
            return None;
        }
        let mut v = values.to_vec();
        v.sort_unstable();
        Some(Spread {
            n: v.len(),
            median_ns: percentile(&v, 0.5),
            p99_ns: percentile(&v, 0.99),
        })
    }
}

/// The `p` quantile (0..=1, nearest rank) of sorted, non-empty `sorted`.
pub fn percentile(sorted: &[u64], p: f64) -> u64 {
    let i = ((sorted.len() as f64 - 1.0) * p.clamp(0.0, 1.0)).round() as usize;
    sorted[i]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run::timebase::StepClock;
    use proptest::prelude::*;

    fn stamp(k: u64, t: u64) -> Stamp {
        let mut s = Stamp::new(k);
        s.t_ns = t;
        s
    }

    #[test]
    fn a_cycle_is_completed_by_the_publish_after_a_receive() {
        let t = Timing::new(Box::new(StepClock::new(1000, 10)), None);
        // A resend without an input completes nothing.
        let mut out = Stamp::new(0);
        let at = t.stamp(&mut out);
        t.published(0, at);
        assert_eq!(t.last(), None);
        t.received(&stamp(3, 900));
        let at = t.stamp(&mut out);
        assert_eq!(out.t_ns, at);
        t.published(3, at);
        let c = t.last().unwrap();
        assert_eq!(
            c,
            CycleTiming {
                k_in: 3,
                sent_ns: 900,
                recv_ns: 1010,
                k_out: 3,
                publish_ns: 1020
            }
        );
        assert_eq!((c.hop_ns(), c.stage_ns()), (110, 10));
    }

    #[test]
    fn the_log_round_trips_and_a_restart_appends() {
        let dir = std::env::temp_dir().join(format!("imsl-timing-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = TimingLog::path(&dir, "learner");
        let _ = std::fs::remove_file(&path);
        for (k, start) in [(0u64, 100u64), (1, 500)] {
            let log = TimingLog::open(&dir, "learner").unwrap();
            let t = Timing::new(Box::new(StepClock::new(start, 7)), Some(log));
            t.received(&stamp(k, start - 50));
            let mut out = Stamp::new(k);
            let at = t.stamp(&mut out);
            t.published(k, at);
        }
        let rows = read_timing(&path).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[1].k_in, 1);
        assert_eq!((rows[1].hop_ns(), rows[1].stage_ns()), (50, 7));
        std::fs::write(&path, format!("{TIMING_HEADER}\n1,2,x,4,5\n")).unwrap();
        let err = read_timing(&path).unwrap_err().to_string();
        assert!(err.contains("line 2") && err.contains("1,2,x,4,5"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn spread_of_known_values() {
        let v: Vec<u64> = (1..=100).collect();
        let s = Spread::of(&v).unwrap();
        assert_eq!((s.n, s.median_ns, s.p99_ns), (100, 51, 99));
        assert_eq!(Spread::of(&[]), None);
    }

    proptest! {
        #[test]
        fn median_and_p99_lie_within_the_values(v in proptest::collection::vec(0u64..1_000_000, 1..200)) {
            let s = Spread::of(&v).unwrap();
            let (lo, hi) = (*v.iter().min().unwrap(), *v.iter().max().unwrap());
            prop_assert!(lo <= s.median_ns && s.median_ns <= s.p99_ns && s.p99_ns <= hi);
        }
    }
}
