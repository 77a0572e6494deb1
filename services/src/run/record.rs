//! `imsl run --record FILE.mcap`: records every topic of a run (actuator states, frames with
//! their camera intrinsics, features, beliefs, commands) and the run's description to MCAP.
//!
//! A [`Recorder`] hands each message to a writer thread (which encodes and compresses it), so
//! the caller only copies. In `--mode inproc` the stage loop calls it once per cycle. In
//! `--mode processes` a [`ProcessRecorder`] thread of the supervisor subscribes to the five
//! topics read-only, like the supervisor's own monitor: it never publishes, it copies each
//! sample out of shared memory at once (so a publisher waits at most for that copy, never for
//! the disk), and the services do not know it exists.

use crate::run::config::Run;
use anyhow::{Context, Result, anyhow};
use imsl_common::msg::{ActuatorState, Belief, Command, FeatureSet, FrameHeader, flags};
use imsl_hw::mcap_io::RecordingWriter;
use imsl_transport::{Transport, TransportError};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender, SyncSender, channel, sync_channel};
use std::thread::JoinHandle;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// Messages queued for the writer thread before the recorder waits (about 48 MB of frames at
/// 640x480 plus the small messages of their cycles).
const QUEUE: usize = 160;
/// How often the process recorder looks at its stop flag while no message arrives.
const POLL: Duration = Duration::from_millis(50);

enum Item {
    State(ActuatorState),
    Frame(FrameHeader, Vec<u8>),
    Features(Box<FeatureSet>),
    Belief(Box<Belief>),
    Command(Command),
}

/// Nanoseconds since the Unix epoch, the log time of a recorded message.
fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// The `imsl` metadata record of a run: what determines it, as text.
pub fn run_metadata(run: &Run) -> Result<BTreeMap<String, String>> {
    let s = &run.spec;
    let mut md = BTreeMap::new();
    md.insert("world".into(), run.world.name().to_string());
    md.insert("world_arg".into(), s.world.clone());
    md.insert("strategy".into(), s.strategy.clone());
    md.insert("seed".into(), s.seed.to_string());
    md.insert("mode".into(), s.mode.name().to_string());
    md.insert("threshold".into(), run.learner.threshold().to_string());
    md.insert("camera".into(), s.camera.clone());
    md.insert("actuator".into(), s.actuator.clone());
    md.insert("run".into(), s.run.clone());
    md.insert(
        "run_spec".into(),
        serde_json::to_string(s).context("encoding the run description")?,
    );
    md.insert("imsl_version".into(), env!("CARGO_PKG_VERSION").into());
    Ok(md)
}

/// Writes a recording on its own thread.
pub struct Recorder {
    tx: Option<SyncSender<(Item, u64)>>,
    spare: Receiver<Vec<u8>>,
    thread: Option<JoinHandle<Result<()>>>,
    path: PathBuf,
}

impl Recorder {
    /// Creates `path` with the metadata `metadata` and starts the writer thread.
    pub fn create(path: &Path, metadata: &BTreeMap<String, String>) -> Result<Recorder> {
        // The services stamp with CLOCK_MONOTONIC; the recording's stamps are wall-clock.
        let to_wall = i128::from(now_ns()) - i128::from(crate::run::timebase::monotonic_ns());
        let to_wall = i64::try_from(to_wall).unwrap_or(0);
        let mut writer = RecordingWriter::create_monotonic(path, metadata, to_wall)
            .with_context(|| format!("--record {}", path.display()))?;
        let (tx, rx) = sync_channel::<(Item, u64)>(QUEUE);
        let (spare_tx, spare) = channel::<Vec<u8>>();
        let thread = std::thread::Builder::new()
            .name("imsl-recorder".into())
            .spawn(move || {
                write_all(&mut writer, rx, spare_tx)
                    .and_then(|()| writer.finish().map_err(anyhow::Error::from))
            })
            .context("starting the recorder thread")?;
        Ok(Recorder {
            tx: Some(tx),
            spare,
            thread: Some(thread),
            path: path.to_path_buf(),
        })
    }

    /// A recorder of `run` into `path`.
    pub fn for_run(path: &Path, run: &Run) -> Result<Recorder> {
        Recorder::create(path, &run_metadata(run)?)
    }

    fn send(&mut self, item: Item) -> Result<()> {
        let t = now_ns();
        let sent = self
            .tx
            .as_ref()
            .is_some_and(|tx| tx.send((item, t)).is_ok());
        if sent {
            return Ok(());
        }
        // The writer thread stopped: its error says why.
        self.tx = None;
        Err(self
            .join()
            .err()
            .unwrap_or_else(|| anyhow!("recording {}: the writer stopped", self.path.display())))
    }

    fn join(&mut self) -> Result<()> {
        self.tx = None;
        match self.thread.take() {
            Some(t) => t
                .join()
                .map_err(|_| anyhow!("the recorder thread panicked"))?
                .with_context(|| format!("recording {}", self.path.display())),
            None => Ok(()),
        }
    }

    pub fn state(&mut self, s: &ActuatorState) -> Result<()> {
        self.send(Item::State(*s))
    }

    /// Copies the frame (into a buffer the writer gave back, if there is one) and queues it.
    pub fn frame(&mut self, h: &FrameHeader, payload: &[u8]) -> Result<()> {
        let len = h.layout().len().min(payload.len());
        let mut buf = self.spare.try_recv().unwrap_or_default();
        buf.clear();
        buf.extend_from_slice(&payload[..len]);
        self.send(Item::Frame(*h, buf))
    }

    pub fn features(&mut self, f: &FeatureSet) -> Result<()> {
        self.send(Item::Features(Box::new(*f)))
    }

    pub fn belief(&mut self, b: &Belief) -> Result<()> {
        self.send(Item::Belief(Box::new(*b)))
    }

    pub fn command(&mut self, c: &Command) -> Result<()> {
        self.send(Item::Command(*c))
    }

    /// Records the messages of one cycle of the in-process loop, in pipeline order.
    pub fn cycle(
        &mut self,
        state: &ActuatorState,
        header: &FrameHeader,
        payload: &[u8],
        features: &FeatureSet,
        belief: &Belief,
        command: &Command,
    ) -> Result<()> {
        self.state(state)?;
        self.frame(header, payload)?;
        self.features(features)?;
        self.belief(belief)?;
        self.command(command)
    }

    /// Writes what is queued, the summary, and closes the file.
    pub fn finish(mut self) -> Result<()> {
        self.join()
    }
}

impl Drop for Recorder {
    /// A recorder dropped on an error path still closes its file with a summary.
    fn drop(&mut self) {
        let _ = self.join();
    }
}

fn write_all(
    w: &mut RecordingWriter,
    rx: Receiver<(Item, u64)>,
    spare: Sender<Vec<u8>>,
) -> Result<()> {
    for (item, t) in rx {
        match item {
            Item::State(s) => w.write_state(&s, t)?,
            Item::Frame(h, payload) => {
                w.write_frame(&h, &payload, t)?;
                // The recorder may be gone already; then the buffer is just freed.
                let _ = spare.send(payload);
            }
            Item::Features(f) => w.write_features(&f, t)?,
            Item::Belief(b) => w.write_belief(&b, t)?,
            Item::Command(c) => w.write_command(&c, t)?,
        }
    }
    Ok(())
}

/// Keeps the first copy of each cycle of a topic (a restarted service resends its last one).
#[derive(Default)]
struct Dedup(Option<u64>);

impl Dedup {
    fn fresh(&mut self, k: u64) -> bool {
        let fresh = self.0.is_none_or(|last| k > last);
        if fresh {
            self.0 = Some(k);
        }
        fresh
    }
}

/// The recorder of a process set: a thread of the supervisor with read-only subscriptions.
pub struct ProcessRecorder {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Result<()>>>,
}

impl ProcessRecorder {
    /// Starts recording run `run` into `path`; returns once every subscription exists, so the
    /// services started afterwards are recorded from their first message.
    pub fn start(run: &Run, path: &Path) -> Result<ProcessRecorder> {
        let recorder = Recorder::for_run(path, run)?;
        let name = run.spec.run.clone();
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = channel::<Result<(), String>>();
        let flag = stop.clone();
        let thread = std::thread::Builder::new()
            .name("imsl-record-sub".into())
            .spawn(move || subscribe_and_record(&name, recorder, &flag, ready_tx))
            .context("starting the recorder")?;
        let mut this = ProcessRecorder {
            stop,
            thread: Some(thread),
        };
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(this),
            Ok(Err(e)) => {
                let _ = this.finish();
                Err(anyhow!("the recorder could not subscribe: {e}"))
            }
            Err(_) => Err(this
                .finish()
                .err()
                .unwrap_or_else(|| anyhow!("the recorder stopped before subscribing"))),
        }
    }

    /// Records what is still queued, then writes the summary and closes the file.
    pub fn finish(&mut self) -> Result<()> {
        self.stop.store(true, Ordering::SeqCst);
        match self.thread.take() {
            Some(t) => t
                .join()
                .map_err(|_| anyhow!("the recorder thread panicked"))?,
            None => Ok(()),
        }
    }
}

impl Drop for ProcessRecorder {
    fn drop(&mut self) {
        let _ = self.finish();
    }
}

fn subscribe_and_record(
    run: &str,
    mut recorder: Recorder,
    stop: &AtomicBool,
    ready: Sender<Result<(), String>>,
) -> Result<()> {
    let ports = (|| -> Result<_, TransportError> {
        let transport = Transport::open(run, "recorder")?;
        let states = transport.subscriber::<ActuatorState>()?;
        let frames = transport.frame_subscriber()?;
        let features = transport.subscriber::<FeatureSet>()?;
        let beliefs = transport.subscriber::<Belief>()?;
        let commands = transport.subscriber::<Command>()?;
        Ok((transport, states, frames, features, beliefs, commands))
    })();
    let (transport, mut states, mut frames, mut features, mut beliefs, mut commands) = match ports {
        Ok(p) => {
            let _ = ready.send(Ok(()));
            p
        }
        Err(e) => {
            let _ = ready.send(Err(e.to_string()));
            return Err(e.into());
        }
    };
    let mut seen: [Dedup; 5] = Default::default();
    loop {
        // Read the stop flag before draining: everything published before it was set is
        // queued for this thread by then and is drained below.
        let stopping = stop.load(Ordering::SeqCst);
        let interrupted = match transport.wait_any(
            &[&states, &frames, &features, &beliefs, &commands],
            Some(POLL),
        ) {
            Ok(_) => false,
            Err(e) if e.is_interrupted() => true,
            Err(e) => return Err(e.into()),
        };
        while let Some(s) = states.try_recv()? {
            if !s.stamp.has(flags::DONE) && seen[0].fresh(s.stamp.k) {
                recorder.state(&s)?;
            }
        }
        while let Some(f) = frames.try_recv()? {
            let h = f.header();
            if !h.stamp.has(flags::DONE) && seen[1].fresh(h.stamp.k) {
                recorder.frame(h, f.payload())?;
            }
        }
        while let Some(f) = features.try_recv()? {
            if !f.stamp.has(flags::DONE) && seen[2].fresh(f.stamp.k) {
                recorder.features(&f)?;
            }
        }
        while let Some(b) = beliefs.try_recv()? {
            if !b.stamp.has(flags::DONE) && seen[3].fresh(b.stamp.k) {
                recorder.belief(&b)?;
            }
        }
        while let Some(c) = commands.try_recv()? {
            // The final command (DONE) is recorded: it marks where the run ended.
            if seen[4].fresh(c.stamp.k) {
                recorder.command(&c)?;
            }
        }
        if stopping || interrupted {
            break;
        }
    }
    drop((states, frames, features, beliefs, commands, transport));
    recorder.finish()
}
