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

use crate::config::Run;
use crate::finish::write_outputs;
use crate::monitor::Monitor;
use crate::outputs::Summary;
use anyhow::{Context, Result};
use imsl_common::learner::Learner;
use imsl_common::msg::{Belief, Command, MAX_ASPECTS, Stamp, flags};
use imsl_common::perception::aspects::AspectBank;
use imsl_common::pipeline::LearnerState;
use std::fs::{File, OpenOptions};
use std::io::Write as _;
use std::path::{Path, PathBuf};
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

/// The learner's run outputs: its monitor, the journal behind it, and where they go.
pub struct NodeOutputs<'a> {
    run: &'a Run,
    out: PathBuf,
    dir: PathBuf,
    monitor: Monitor,
    journal: File,
    journal_path: PathBuf,
    last_write: Option<Instant>,
    /// Pairs recorded since the last write.
    unwritten: bool,
}

impl<'a> NodeOutputs<'a> {
    /// Outputs of `run` written under `out`, with the journal in the run folder `dir`. A learner
    /// resumed from `resumed` replays the journal up to that checkpoint's last command; a fresh
    /// learner starts a new journal.
    pub fn open(
        run: &'a Run,
        dir: &Path,
        out: &Path,
        resumed: Option<&LearnerState>,
    ) -> Result<NodeOutputs<'a>> {
        let journal_path = dir.join(JOURNAL_FILE);
        let mut monitor = crate::inproc::monitor(run);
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
        let mut outputs = NodeOutputs {
            run,
            out: out.to_path_buf(),
            dir: dir.to_path_buf(),
            monitor,
            journal,
            journal_path,
            last_write: None,
            // Nothing to write before the first cycle.
            unwritten: !monitor_empty,
        };
        outputs.seek_end()?;
        Ok(outputs)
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
    /// the learner checkpoint of that cycle is written.
    pub fn record(&mut self, belief: &Belief, command: &Command) -> Result<()> {
        self.journal
            .write_all(&encode_pair(belief, command))
            .with_context(|| format!("appending to {}", self.journal_path.display()))?;
        self.monitor.observe(belief, command);
        self.unwritten = true;
        Ok(())
    }

    /// Whether the outputs are due: the learner just finished (its `DONE` command) or
    /// [`OUTPUT_INTERVAL`] passed since the last write.
    pub fn due(&self, command: &Command) -> bool {
        command.stamp.has(flags::DONE)
            || self
                .last_write
                .is_none_or(|t| t.elapsed() >= OUTPUT_INTERVAL)
    }

    /// Writes the outputs for `learner` (each file atomically), with the aspects from the
    /// aspect-inference checkpoint in the run folder (an empty bank without one).
    pub fn write(&mut self, learner: &Learner) -> Result<Summary> {
        let bank = match crate::service::aspects_checkpoint(&self.dir)? {
            Some(state) => state.bank,
            None => AspectBank::new(self.run.aspects.clone()),
        };
        // Without a supervisor the services' start records count the restarts.
        let restarts = crate::status::run_restarts(&self.dir)?;
        let summary = write_outputs(&self.out, self.run, &self.monitor, learner, &bank, restarts)?;
        self.last_write = Some(Instant::now());
        self.unwritten = false;
        Ok(summary)
    }

    /// At the end of the service: writes the outputs unless the last write holds everything.
    pub fn finish(&mut self, learner: &Learner) -> Result<Option<Summary>> {
        if self.unwritten {
            self.write(learner).map(Some)
        } else {
            Ok(None)
        }
    }

    /// Where the outputs go.
    pub fn out(&self) -> &Path {
        &self.out
    }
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
