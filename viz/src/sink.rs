//! The sink: a bounded queue to a thread that owns the Rerun recording stream. Sending never
//! blocks; a frame that finds the queue full is dropped and counted. What the thread does with
//! a frame is a [`Show`]: the session [`Views`] here, the simulation's views in `sim-bridge`.

use std::path::PathBuf;
use std::str::FromStr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{SyncSender, TrySendError};
use std::thread::JoinHandle;

use thiserror::Error;

use crate::views::Frame;
#[cfg(feature = "rerun")]
use crate::views::Views;

/// The application id every process logs under, so that the viewer merges the streams of one
/// recording id (the daemon's and the simulation's) and applies one blueprint to them.
pub const APP: &str = "ergodic";

/// Where frames go.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Target {
    /// Nowhere: the sink costs one branch.
    Off,
    /// An `.rrd` file.
    Save(PathBuf),
    /// A viewer (or server) at a gRPC URL, `rerun+http://127.0.0.1:9876/proxy`.
    Connect(String),
    /// Both: written as `FILE.rrd,URL`.
    Both(PathBuf, String),
}

/// A sink that cannot be set up.
#[derive(Debug, Error)]
pub enum VizError {
    /// The target text is none of the three forms.
    #[error(
        "rerun target {0:?}: use \"off\", a file ending in .rrd, a URL like rerun+http://127.0.0.1:9876/proxy, or FILE.rrd,URL for both"
    )]
    BadTarget(String),
    /// This build has no Rerun (the `rerun` feature is off), so only "off" is a target.
    #[error(
        "rerun target {0:?}: this binary was built without Rerun (the `viz` feature); \"off\" is the only target"
    )]
    NotBuilt(String),
    /// Rerun refused to open the stream.
    #[error("rerun: {0}")]
    Rerun(String),
    /// The sink's thread could not start.
    #[error("cannot start the rerun thread: {0}")]
    Thread(std::io::Error),
}

impl FromStr for Target {
    type Err = VizError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if let Some((file, url)) = s.split_once(',') {
            return match (file.parse(), url.parse()) {
                (Ok(Self::Save(p)), Ok(Self::Connect(u))) => Ok(Self::Both(p, u)),
                _ => Err(VizError::BadTarget(s.to_string())),
            };
        }
        if s == "off" {
            Ok(Self::Off)
        } else if s.starts_with("rerun+http://") || s.starts_with("rerun+https://") {
            Ok(Self::Connect(s.to_string()))
        } else if s.ends_with(".rrd") {
            Ok(Self::Save(PathBuf::from(s)))
        } else {
            Err(VizError::BadTarget(s.to_string()))
        }
    }
}

/// What the queue carries: frames, and the stop that ends the thread even while handles
/// live on elsewhere.
enum Msg<F> {
    Frame(F),
    Stop,
}

/// What the sink's thread does with frames.
pub trait Show: Send + 'static {
    /// What is sent.
    type Frame: Send + 'static;
    /// Logs one frame.
    fn show(&mut self, frame: Self::Frame);
    /// Flushes, once the queue is closed.
    fn finish(self);
}

#[cfg(feature = "rerun")]
impl Show for Views {
    type Frame = Frame;
    fn show(&mut self, frame: Frame) {
        self.log(frame);
    }
    fn finish(self) {
        Views::finish(self);
    }
}

/// Whether `id` can name a recording: 1-64 letters, digits, `-`, `_` or `.` (it travels on
/// command lines and in file names).
pub fn valid_recording_id(id: &str) -> bool {
    (1..=64).contains(&id.len())
        && id
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
}

/// How the recording stream is opened.
#[derive(Default)]
pub struct StreamOptions {
    /// The recording id; processes that share one are merged into one recording by the
    /// viewer (random when `None`).
    pub recording_id: Option<String>,
    /// The layout the viewer opens with (the viewer's own when `None`).
    #[cfg(feature = "rerun")]
    pub blueprint: Option<rerun::blueprint::Blueprint>,
}

/// Frames queued before new ones are dropped.
pub const QUEUE: usize = 4096;

/// A running sink of frames `F`.
pub struct Sink<F: Send + 'static = Frame> {
    handle: SinkHandle<F>,
    thread: Option<JoinHandle<()>>,
}

impl Sink<Frame> {
    /// Starts a sink of session frames shown by the session views.
    #[cfg(feature = "rerun")]
    pub fn start(target: &Target, options: StreamOptions) -> Result<Self, VizError> {
        Self::start_with(target, options, Views::new)
    }

    /// Without Rerun only the off sink exists.
    #[cfg(not(feature = "rerun"))]
    pub fn start(target: &Target, _options: StreamOptions) -> Result<Self, VizError> {
        match target {
            Target::Off => Ok(Self::off()),
            t => Err(VizError::NotBuilt(format!("{t:?}"))),
        }
    }
}

impl<F: Send + 'static> Sink<F> {
    /// A sink that does nothing.
    pub fn off() -> Self {
        Self {
            handle: SinkHandle::off(),
            thread: None,
        }
    }

    /// Opens the target and starts the sink's thread, which shows frames with the [`Show`]
    /// that `views` makes from the stream.
    #[cfg(feature = "rerun")]
    pub fn start_with<V, M>(
        target: &Target,
        options: StreamOptions,
        views: M,
    ) -> Result<Self, VizError>
    where
        V: Show<Frame = F>,
        M: FnOnce(rerun::RecordingStream) -> V + Send + 'static,
    {
        let mut builder = rerun::RecordingStreamBuilder::new(APP);
        if let Some(id) = options.recording_id {
            builder = builder.recording_id(id);
        }
        if let Some(bp) = options.blueprint {
            builder = builder.with_blueprint(bp);
        }
        let rec = match target {
            Target::Off => return Ok(Self::off()),
            Target::Save(p) => builder.save(p),
            Target::Connect(url) => builder.connect_grpc_opts(url.clone()),
            Target::Both(p, url) => {
                let uri: rerun::external::re_uri::ProxyUri = url
                    .parse()
                    .map_err(|e| VizError::Rerun(format!("{url}: {e}")))?;
                let file = rerun::sink::FileSink::new(p)
                    .map_err(|e| VizError::Rerun(format!("{}: {e}", p.display())))?;
                builder.set_sinks((rerun::sink::GrpcSink::new(uri), file))
            }
        }
        .map_err(|e| VizError::Rerun(e.to_string()))?;
        let (tx, rx) = std::sync::mpsc::sync_channel::<Msg<F>>(QUEUE);
        let thread = std::thread::Builder::new()
            .name("rerun".into())
            .spawn(move || {
                let mut views = views(rec);
                while let Ok(Msg::Frame(f)) = rx.recv() {
                    views.show(f);
                }
                views.finish();
            })
            .map_err(VizError::Thread)?;
        Ok(Self {
            handle: SinkHandle {
                tx: Some(tx),
                dropped: Arc::new(AtomicU64::new(0)),
            },
            thread: Some(thread),
        })
    }

    /// Whether frames go anywhere (build them only then).
    pub fn enabled(&self) -> bool {
        self.handle.enabled()
    }

    /// Queues a frame, or drops and counts it when the queue is full. Never blocks.
    pub fn send(&self, frame: F) {
        self.handle.send(frame);
    }

    /// Queues a frame, waiting for room: for offline tools, where nothing must be dropped.
    pub fn send_wait(&self, frame: F) {
        self.handle.send_wait(frame);
    }

    /// Frames dropped so far.
    pub fn dropped(&self) -> u64 {
        self.handle.dropped.load(Ordering::Relaxed)
    }

    /// A handle that sends to the same queue.
    pub fn handle(&self) -> SinkHandle<F> {
        self.handle.clone()
    }

    /// Logs what is queued before this call, flushes and stops; later sends are dropped.
    pub fn close(mut self) {
        self.stop();
    }

    fn stop(&mut self) {
        if let Some(tx) = self.handle.tx.take() {
            let _ = tx.send(Msg::Stop);
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl<F: Send + 'static> Drop for Sink<F> {
    fn drop(&mut self) {
        self.stop();
    }
}

/// A clonable sender into a [`Sink`] (one per session thread).
pub struct SinkHandle<F: Send + 'static = Frame> {
    tx: Option<SyncSender<Msg<F>>>,
    dropped: Arc<AtomicU64>,
}

impl<F: Send + 'static> Clone for SinkHandle<F> {
    fn clone(&self) -> Self {
        Self {
            tx: self.tx.clone(),
            dropped: self.dropped.clone(),
        }
    }
}

impl<F: Send + 'static> SinkHandle<F> {
    /// A handle that sends nowhere.
    pub fn off() -> Self {
        Self {
            tx: None,
            dropped: Arc::new(AtomicU64::new(0)),
        }
    }

    /// Whether frames go anywhere.
    pub fn enabled(&self) -> bool {
        self.tx.is_some()
    }

    /// Queues a frame, waiting for room: for offline runs (a lockstep simulation), where
    /// nothing must be dropped and no real-time loop waits.
    pub fn send_wait(&self, frame: F) {
        if let Some(tx) = &self.tx
            && tx.send(Msg::Frame(frame)).is_err()
        {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Queues a frame, or drops and counts it when the queue is full. Never blocks.
    pub fn send(&self, frame: F) {
        if let Some(tx) = &self.tx {
            match tx.try_send(Msg::Frame(frame)) {
                Ok(()) => {}
                Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                    self.dropped.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn targets_parse_and_bad_ones_say_what_is_expected() {
        assert_eq!("off".parse::<Target>().unwrap(), Target::Off);
        assert_eq!(
            "out/demo.rrd".parse::<Target>().unwrap(),
            Target::Save("out/demo.rrd".into())
        );
        assert!(matches!(
            "rerun+http://127.0.0.1:9876/proxy"
                .parse::<Target>()
                .unwrap(),
            Target::Connect(_)
        ));
        assert_eq!(
            "a.rrd,rerun+http://127.0.0.1:9876/proxy"
                .parse::<Target>()
                .unwrap(),
            Target::Both("a.rrd".into(), "rerun+http://127.0.0.1:9876/proxy".into())
        );
        assert!("a.rrd,b.rrd".parse::<Target>().is_err());
        let e = "viewer".parse::<Target>().unwrap_err().to_string();
        assert!(e.contains("rerun+http"), "{e}");
    }

    #[test]
    fn an_off_sink_takes_frames_and_does_nothing() {
        let s = Sink::<Frame>::off();
        assert!(!s.enabled());
        s.send(Frame::Reset {
            session: "a".into(),
            index: 0,
        });
        assert_eq!(s.dropped(), 0);
    }
}
