//! The sink: a bounded queue to a thread that owns the Rerun recording stream. Sending never
//! blocks; a frame that finds the queue full is dropped and counted.

use std::path::PathBuf;
use std::str::FromStr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{SyncSender, TrySendError, sync_channel};
use std::thread::JoinHandle;

use thiserror::Error;

use crate::views::{Frame, Views};

/// Where frames go.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Target {
    /// Nowhere: the sink costs one branch.
    Off,
    /// An `.rrd` file.
    Save(PathBuf),
    /// A viewer (or server) at a gRPC URL, `rerun+http://127.0.0.1:9876/proxy`.
    Connect(String),
}

/// A sink that cannot be set up.
#[derive(Debug, Error)]
pub enum VizError {
    /// The target text is none of the three forms.
    #[error(
        "rerun target {0:?}: use \"off\", a file ending in .rrd, or a URL like rerun+http://127.0.0.1:9876/proxy"
    )]
    BadTarget(String),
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
enum Msg {
    Frame(Frame),
    Stop,
}

/// Frames queued before new ones are dropped.
pub const QUEUE: usize = 4096;

/// A running sink.
pub struct Sink {
    handle: SinkHandle,
    thread: Option<JoinHandle<()>>,
}

impl Sink {
    /// A sink that does nothing.
    pub fn off() -> Self {
        Self {
            handle: SinkHandle::off(),
            thread: None,
        }
    }

    /// Opens the target and starts the sink's thread; `app` names the recording.
    pub fn start(target: &Target, app: &'static str) -> Result<Self, VizError> {
        let builder = rerun::RecordingStreamBuilder::new(app);
        let rec = match target {
            Target::Off => return Ok(Self::off()),
            Target::Save(p) => builder.save(p),
            Target::Connect(url) => builder.connect_grpc_opts(url.clone()),
        }
        .map_err(|e| VizError::Rerun(e.to_string()))?;
        let (tx, rx) = sync_channel::<Msg>(QUEUE);
        let thread = std::thread::Builder::new()
            .name("rerun".into())
            .spawn(move || {
                let mut views = Views::new(rec);
                while let Ok(Msg::Frame(f)) = rx.recv() {
                    views.log(f);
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
    pub fn send(&self, frame: Frame) {
        self.handle.send(frame);
    }

    /// Queues a frame, waiting for room: for offline tools, where nothing must be dropped.
    pub fn send_wait(&self, frame: Frame) {
        if let Some(tx) = &self.handle.tx
            && tx.send(Msg::Frame(frame)).is_err()
        {
            self.handle.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Frames dropped so far.
    pub fn dropped(&self) -> u64 {
        self.handle.dropped.load(Ordering::Relaxed)
    }

    /// A handle that sends to the same queue.
    pub fn handle(&self) -> SinkHandle {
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

impl Drop for Sink {
    fn drop(&mut self) {
        self.stop();
    }
}

/// A clonable sender into a [`Sink`] (one per session thread).
#[derive(Clone)]
pub struct SinkHandle {
    tx: Option<SyncSender<Msg>>,
    dropped: Arc<AtomicU64>,
}

impl SinkHandle {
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

    /// Queues a frame, or drops and counts it when the queue is full. Never blocks.
    pub fn send(&self, frame: Frame) {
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
        let e = "viewer".parse::<Target>().unwrap_err().to_string();
        assert!(e.contains("rerun+http"), "{e}");
    }

    #[test]
    fn an_off_sink_takes_frames_and_does_nothing() {
        let s = Sink::off();
        assert!(!s.enabled());
        s.send(Frame::Reset {
            session: "a".into(),
            index: 0,
        });
        assert_eq!(s.dropped(), 0);
    }
}
