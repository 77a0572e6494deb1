//! The run's outputs written by the learner service itself when no supervisor does (services
//! started on their own, e.g. as systemd units): the learner feeds a [`Monitor`] with each
//! belief and the command it decided, and writes summary.json, trace.csv, atg.json, atg.dot and
//! metrics.png (with the supervisor's writers, [`write_outputs`]) when it finishes, when it is
//! stopped, and as periodic checkpoints.
//!
//! So a restarted learner continues the trace, every (belief, command) pair is appended to a
//! journal in the run folder before the learner checkpoint of that cycle is written; on resume
//! the pairs up to the checkpoint's last command are replayed into a fresh monitor (later ones,
//! from a cycle the checkpoint does not hold, are cut off).
//!
//! The writes (five files, each fsynced and renamed into place, and the plot) take tens to
//! hundreds of milliseconds, so they are off the learner's cycle: the cycle hands an
//! [`OutputWriter`] thread a snapshot (the trace rows added since the last one, the action
//! count and a copy of the learner) and goes on; the thread writes it with the same atomic
//! writers. One write is in flight at a time (a periodic write that comes due while one is
//! running waits for the next cycle); at the end the learner waits for the last write, and a
//! failed write fails the learner at its next cycle.

use crate::report::finish::write_outputs_from;
use crate::report::monitor::{Monitor, TraceRow};
use crate::report::outputs::Summary;
use crate::run::config::Run;
use anyhow::{Context, Result, anyhow};
use imsl_common::learner::Learner;
use imsl_common::msg::{Belief, Command, MAX_ASPECTS, Stamp, flags};
use imsl_common::perception::aspects::AspectBank;
use imsl_common::pipeline::LearnerState;
use std::fs::{File, OpenOptions};
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, Sender, TryRecvError, channel};
use std::time::{Duration, Instant};

/// The journal of (belief, command) pairs inside a run folder.
pub const JOURNAL_FILE: &str = "monitor.journal";
/// How often the outputs are rewritten while the run goes on.
pub const OUTPUT_INTERVAL: Duration = Duration::from_secs(10);

fn put_stamp(out: &mut Vec<u8>, s: &Stamp) {
    out.extend_from_slice(&s.k.to_le_bytes());
    out.extend_from_slice(&s.t_ns.to_le_bytes());
    out.extend_from_slice(&s.version.to_le_bytes());
    out.extend_from_slice(&s.flags.to_le_bytes());
}

/// One journal record: its length (u32, excluding itself), then the belief (stamp, theta,
/// action, count, probs) and the command (stamp, action, aspects, theta, m1, m2 min/median/
/// max), little-endian.
pub fn encode_pair(belief: &Belief, command: &Command) -> Vec<u8> {
    let mut body = Vec::with_capacity(128 + 8 * belief.probs().len());
    put_stamp(&mut body, &belief.stamp);
    body.extend_from_slice(&belief.theta.to_le_bytes());
    body.extend_from_slice(&belief.action.to_le_bytes());
    let probs = belief.probs();
    body.extend_from_slice(&(probs.len() as u32).to_le_bytes());
    for p in probs {
        body.extend_from_slice(&p.to_le_bytes());
    }
    put_stamp(&mut body, &command.stamp);
    body.extend_from_slice(&command.action.to_le_bytes());
    body.extend_from_slice(&command.aspects.to_le_bytes());
    for x in [
        command.theta,
        command.m1,
        command.m2_min,
        command.m2_median,
        command.m2_max,
    ] {
        body.extend_from_slice(&x.to_le_bytes());
    }
    let mut out = Vec::with_capacity(4 + body.len());
    out.extend_from_slice(&(body.len() as u32).to_le_bytes());
    out.extend_from_slice(&body);
    out
}

struct Cursor<'a>(&'a [u8]);

impl Cursor<'_> {
    fn take<const N: usize>(&mut self) -> Option<[u8; N]> {
        let (head, rest) = self.0.split_at_checked(N)?;
        self.0 = rest;
        head.try_into().ok()
    }
    fn u32(&mut self) -> Option<u32> {
        self.take().map(u32::from_le_bytes)
    }
    fn u64(&mut self) -> Option<u64> {
        self.take().map(u64::from_le_bytes)
    }
    fn f64(&mut self) -> Option<f64> {
        self.take().map(f64::from_le_bytes)
    }
    fn stamp(&mut self) -> Option<Stamp> {
        Some(Stamp {
            k: self.u64()?,
            t_ns: self.u64()?,
            version: self.u32()?,
            flags: self.u32()?,
        })
    }
}

fn decode_body(body: &[u8]) -> Option<(Box<Belief>, Command)> {
    let mut c = Cursor(body);
    let mut belief = Box::<Belief>::default();
    belief.stamp = c.stamp()?;
    belief.theta = c.f64()?;
    belief.action = c.u32()?;
    let count = c.u32()?;
    if count as usize > MAX_ASPECTS {
        return None;
    }
    belief.count = count;
    for p in belief.probs.iter_mut().take(count as usize) {
        *p = c.f64()?;
    }
    let command = Command {
        stamp: c.stamp()?,
        action: c.u32()?,
        aspects: c.u32()?,
        theta: c.f64()?,
        m1: c.f64()?,
        m2_min: c.f64()?,
        m2_median: c.f64()?,
        m2_max: c.f64()?,
    };
    c.0.is_empty().then_some((belief, command))
}

/// The pairs of a journal, in order, with the byte length each ends at; a torn or malformed
/// tail (a write cut off by a kill) ends the list.
pub fn decode_journal(bytes: &[u8]) -> Vec<(Box<Belief>, Command, usize)> {
    let mut pairs = Vec::new();
    let mut at = 0;
    while let Some(len) = bytes
        .get(at..at + 4)
        .and_then(|b| <[u8; 4]>::try_from(b).ok())
    {
        let end = at + 4 + u32::from_le_bytes(len) as usize;
        let Some((belief, command)) = bytes.get(at + 4..end).and_then(decode_body) else {
            break;
        };
        pairs.push((belief, command, end));
        at = end;
    }
    pairs
}

/// A snapshot of what the outputs are written from, handed to the [`OutputWriter`].
struct Job {
    /// Trace rows added since the previous job.
    rows: Vec<TraceRow>,
    actions: u64,
    learner: Learner,
}

/// The thread that writes a deployed learner's outputs: run [`OutputWriter::run`] on a thread
/// of its own (it ends when its [`NodeOutputs`] is dropped).
pub struct OutputWriter<'a> {
    run: &'a Run,
    out: PathBuf,
    dir: PathBuf,
    jobs: Receiver<Job>,
    done: Sender<Result<Summary, String>>,
}

impl OutputWriter<'_> {
    /// Writes each snapshot it is handed, in order, until its [`NodeOutputs`] is gone. The
    /// thread runs at the default scheduling and a lower nice value than the service, so that
    /// under `SCHED_FIFO` or on a busy core it yields to the control loop.
    pub fn run(self) {
        // SAFETY: changes the scheduling of this thread only; lowering it is always permitted,
        // and a failure leaves the thread as it was.
        unsafe {
            let param = libc::sched_param { sched_priority: 0 };
            libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_OTHER, &param);
            let tid = libc::gettid() as libc::id_t;
            libc::setpriority(libc::PRIO_PROCESS, tid, 10);
        }
        let mut rows = Vec::new();
        for job in self.jobs.iter() {
            rows.extend(job.rows);
            let written = write_snapshot(
                self.run,
                &self.dir,
                &self.out,
                (&rows, job.actions),
                &job.learner,
            );
            if self
                .done
                .send(written.map_err(|e| crate::error_line(&e)))
                .is_err()
            {
                break;
            }
        }
    }
}

/// Writes the outputs of one snapshot (each file atomically), with the aspects from the
/// aspect-inference checkpoint in the run folder (an empty bank without one) and the restarts
/// from the services' start records.
fn write_snapshot(
    run: &Run,
    dir: &Path,
    out: &Path,
    trace: (&[TraceRow], u64),
    learner: &Learner,
) -> Result<Summary> {
    let bank = match crate::node::checkpoint::aspects_checkpoint(dir)? {
        Some(state) => state.bank,
        None => AspectBank::new(run.aspects.clone()),
    };
    // Without a supervisor the services' start records count the restarts.
    let restarts = crate::run::status::run_restarts(dir)?;
    write_outputs_from(out, run, trace, learner, &bank, restarts)
}

/// The learner's run outputs: its monitor, the journal behind it, and the writer thread's
/// channels.
pub struct NodeOutputs {
    out: PathBuf,
    monitor: Monitor,
    journal: File,
    journal_path: PathBuf,
    jobs: Sender<Job>,
    done: Receiver<Result<Summary, String>>,
    /// Snapshots handed to the writer and not yet written.
    in_flight: usize,
    /// Trace rows already handed to the writer.
    rows_sent: usize,
    last_write: Option<Instant>,
    /// Pairs recorded since the last snapshot.
    unwritten: bool,
}

impl NodeOutputs {
    /// Outputs of `run` written under `out`, with the journal in the run folder `dir`, and the
    /// writer that writes them (to run on its own thread). A learner resumed from `resumed`
    /// replays the journal up to that checkpoint's last command; a fresh learner starts a new
    /// journal.
    pub fn open<'a>(
        run: &'a Run,
        dir: &Path,
        out: &Path,
        resumed: Option<&LearnerState>,
    ) -> Result<(NodeOutputs, OutputWriter<'a>)> {
        let journal_path = dir.join(JOURNAL_FILE);
        let mut monitor = crate::run::factory::monitor(run);
        let mut keep = 0u64;
        if let Some(last_k) = resumed.and_then(|s| s.last_command).map(|c| c.k)
            && journal_path.exists()
        {
            let bytes = std::fs::read(&journal_path)
                .with_context(|| format!("reading {}", journal_path.display()))?;
            for (belief, command, end) in decode_journal(&bytes) {
                if command.stamp.k > last_k {
                    break;
                }
                monitor.observe(&belief, &command);
                keep = end as u64;
            }
        }
        let journal = OpenOptions::new()
            .create(true)
            .write(true)
            .truncate(false)
            .open(&journal_path)
            .with_context(|| format!("opening {}", journal_path.display()))?;
        // Pairs past the checkpoint (or all, for a fresh learner) are cut off.
        journal
            .set_len(keep)
            .with_context(|| format!("truncating {}", journal_path.display()))?;
        let monitor_empty = monitor.rows().is_empty() && !monitor.progress().done;
        let (jobs, job_rx) = channel();
        let (done_tx, done) = channel();
        let writer = OutputWriter {
            run,
            out: out.to_path_buf(),
            dir: dir.to_path_buf(),
            jobs: job_rx,
            done: done_tx,
        };
        let mut outputs = NodeOutputs {
            out: out.to_path_buf(),
            monitor,
            journal,
            journal_path,
            jobs,
            done,
            in_flight: 0,
            rows_sent: 0,
            last_write: None,
            // Nothing to write before the first cycle.
            unwritten: !monitor_empty,
        };
        outputs.seek_end()?;
        Ok((outputs, writer))
    }

    fn seek_end(&mut self) -> Result<()> {
        use std::io::Seek as _;
        self.journal
            .seek(std::io::SeekFrom::End(0))
            .with_context(|| format!("seeking {}", self.journal_path.display()))?;
        Ok(())
    }

    /// The monitor fed so far.
    pub fn monitor(&self) -> &Monitor {
        &self.monitor
    }

    /// Journals and monitors the belief of a cycle and the command decided from it; call before
    /// the learner checkpoint of that cycle is written. Fails if a write of the writer thread
    /// failed since the last call.
    pub fn record(&mut self, belief: &Belief, command: &Command) -> Result<()> {
        self.collect()?;
        self.journal
            .write_all(&encode_pair(belief, command))
            .with_context(|| format!("appending to {}", self.journal_path.display()))?;
        self.monitor.observe(belief, command);
        self.unwritten = true;
        Ok(())
    }

    /// Takes the results of finished writes without waiting; the error of a failed one.
    fn collect(&mut self) -> Result<Option<Summary>> {
        let mut last = None;
        while self.in_flight > 0 {
            match self.done.try_recv() {
                Ok(written) => {
                    self.in_flight -= 1;
                    last = Some(written.map_err(|e| anyhow!("writing the outputs: {e}"))?);
                }
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => bail_writer()?,
            }
        }
        Ok(last)
    }

    /// Whether the outputs are due: the learner just finished (its `DONE` command), or
    /// [`OUTPUT_INTERVAL`] passed since the last write and none is in flight.
    pub fn due(&self, command: &Command) -> bool {
        command.stamp.has(flags::DONE)
            || (self.in_flight == 0
                && self
                    .last_write
                    .is_none_or(|t| t.elapsed() >= OUTPUT_INTERVAL))
    }

    /// Hands the writer thread a snapshot of the outputs for `learner`; returns at once.
    pub fn write(&mut self, learner: &Learner) -> Result<()> {
        let rows = self.monitor.rows()[self.rows_sent..].to_vec();
        let job = Job {
            rows,
            actions: self.monitor.progress().actions,
            learner: learner.clone(),
        };
        if self.jobs.send(job).is_err() {
            return bail_writer();
        }
        self.rows_sent = self.monitor.rows().len();
        self.in_flight += 1;
        self.last_write = Some(Instant::now());
        self.unwritten = false;
        Ok(())
    }

    /// At the end of the service: hands over a last snapshot unless the last one holds
    /// everything, and waits until every write is done. The summary of the last write made.
    pub fn finish(&mut self, learner: &Learner) -> Result<Option<Summary>> {
        if self.unwritten {
            self.write(learner)?;
        }
        let mut last = None;
        while self.in_flight > 0 {
            let Ok(written) = self.done.recv() else {
                return bail_writer();
            };
            self.in_flight -= 1;
            last = Some(written.map_err(|e| anyhow!("writing the outputs: {e}"))?);
        }
        Ok(last)
    }

    /// Where the outputs go.
    pub fn out(&self) -> &Path {
        &self.out
    }
}

fn bail_writer<T>() -> Result<T> {
    Err(anyhow!(
        "the output writer thread stopped (it panicked or was not started)"
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pair(k: u64, n: usize) -> (Box<Belief>, Command) {
        let mut b = Box::<Belief>::default();
        b.stamp = Stamp::new(k);
        b.theta = 0.25 * k as f64;
        b.action = 3;
        b.count = n as u32;
        for i in 0..n {
            b.probs[i] = 1.0 / n as f64;
        }
        let c = Command {
            stamp: Stamp {
                flags: flags::DONE,
                ..Stamp::new(k)
            },
            action: 1,
            aspects: n as u32,
            theta: -0.5,
            m1: f64::NAN,
            m2_min: 1e-300,
            m2_median: 0.1,
            m2_max: 7.0,
        };
        (b, c)
    }

    fn room(actions: u64) -> Run {
        crate::run::config::test_room(actions, 1)
    }

    /// A belief of cycle `k` sure of aspect 0 and the command of action 1 decided from it.
    fn cycle(k: u64) -> (Box<Belief>, Command) {
        let (mut b, mut c) = pair(k, 1);
        b.probs[0] = 1.0;
        c.stamp = Stamp::new(k);
        c.action = 1;
        (b, c)
    }

    /// Snapshots go to the writer thread without waiting; the end waits for the last one, whose
    /// files hold every cycle recorded.
    #[test]
    fn the_writer_thread_writes_every_snapshot_and_the_end_waits_for_it() {
        let run = room(10);
        let tmp = std::env::temp_dir().join(format!("imsl-node-outputs-{}", std::process::id()));
        let (dir, out) = (tmp.join("run"), tmp.join("out"));
        std::fs::create_dir_all(&dir).unwrap();
        let learner = crate::run::factory::learner_stage(&run, None)
            .unwrap()
            .learner()
            .clone();
        std::thread::scope(|scope| {
            let (mut outputs, writer) = NodeOutputs::open(&run, &dir, &out, None).unwrap();
            scope.spawn(move || writer.run());
            let (b, c) = cycle(0);
            assert!(outputs.due(&c), "the first cycle is written at once");
            outputs.record(&b, &c).unwrap();
            outputs.write(&learner).unwrap();
            // The next periodic write waits its interval; the end of the run does not.
            assert!(!outputs.due(&c));
            let mut end = c;
            end.stamp.flags |= flags::DONE;
            assert!(outputs.due(&end));
            for k in 1..5 {
                let (b, c) = cycle(k);
                outputs.record(&b, &c).unwrap();
            }
            let summary = outputs.finish(&learner).unwrap().expect("a last write");
            assert_eq!(summary.actions, 5);
            assert_eq!(outputs.in_flight, 0);
            let trace = std::fs::read_to_string(out.join("trace.csv")).unwrap();
            assert_eq!(trace.lines().count(), 1 + 5, "{trace}");
            // Nothing new: the end writes nothing more.
            assert!(outputs.finish(&learner).unwrap().is_none());
        });
        // A writer that is not running is an error at the end, not a hang.
        let (mut outputs, writer) = NodeOutputs::open(&run, &dir, &out, None).unwrap();
        drop(writer);
        let (b, c) = cycle(0);
        outputs.record(&b, &c).unwrap();
        let e = format!("{:#}", outputs.finish(&learner).unwrap_err());
        assert!(e.contains("output writer"), "{e}");
        std::fs::remove_dir_all(&tmp).unwrap();
    }

    #[test]
    fn pairs_round_trip_bit_for_bit_and_a_torn_tail_is_dropped() {
        let mut bytes = Vec::new();
        let pairs: Vec<_> = (0..4).map(|k| pair(k, k as usize)).collect();
        for (b, c) in &pairs {
            bytes.extend(encode_pair(b, c));
        }
        let full = bytes.len();
        bytes.extend(&encode_pair(&pairs[1].0, &pairs[1].1)[..10]);
        let got = decode_journal(&bytes);
        assert_eq!(got.len(), 4);
        assert_eq!(got.last().unwrap().2, full);
        for ((b, c, _), (eb, ec)) in got.iter().zip(&pairs) {
            assert_eq!(b.stamp, eb.stamp);
            assert_eq!(b.probs(), eb.probs());
            assert_eq!(b.theta, eb.theta);
            assert_eq!(c.m1.to_bits(), ec.m1.to_bits());
            assert_eq!(c.stamp, ec.stamp);
            assert_eq!((c.m2_min, c.m2_median, c.m2_max), (ec.m2_min, 0.1, 7.0));
        }
        assert!(decode_journal(&[1, 2]).is_empty());
    }
}
