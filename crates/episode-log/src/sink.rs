//! The file's lifecycle: one MCAP file written as `<path>.partial` through the `foxglove` SDK,
//! its channels, messages stamped and counted per channel, and the final rename.
//!
//! Every sink has its own [`foxglove::Context`] (never the process-global one), so two logs in
//! one process never share channels, and channel ids in the file follow the order in which the
//! topics are first written: the bytes depend only on what was logged. A live WebSocket server
//! ([`crate::live`]) can be attached to the same context to serve the same topics while training.
//!
//! The sink knows nothing about episodes: [`crate::McapLogger`] decides what is written when.
//! A sink dropped without [`Sink::finish`] (an error, a panic) removes its `.partial` file,
//! unless [`Sink::sync_point`] was called: from then on the `.partial` file is kept, because
//! its first `sync_point` bytes are a valid MCAP prefix that [`crate::recover::close_prefix`]
//! turns into a readable log (a crash-safe run records that length in its checkpoint).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{self, BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use foxglove::messages::{FrameTransforms, JointStates, Log, SceneUpdate};
use foxglove::{
    Context, Encode, McapWriteOptions, McapWriterHandle, PartialMetadata, RawChannel, Schema,
};

use crate::error::LogError;
use crate::messages::{Episode, Iteration, Step, Steps};
use crate::{
    CONFIG_METADATA, TOPIC_EPISODE, TOPIC_ITERATION, TOPIC_JOINTS, TOPIC_LOG, TOPIC_SCENE,
    TOPIC_STEP, TOPIC_TRANSFORMS,
};

/// `<path>.partial`, next to `path`.
pub fn partial_path(path: &Path) -> Option<PathBuf> {
    let name = path.file_name()?;
    let mut partial = name.to_os_string();
    partial.push(".partial");
    Some(path.with_file_name(partial))
}

/// The topics of a log, in the order of [`Channels`] (and of [`SinkStats::messages`]).
pub(crate) const TOPICS: [&str; 7] = [
    TOPIC_TRANSFORMS,
    TOPIC_SCENE,
    TOPIC_JOINTS,
    TOPIC_STEP,
    TOPIC_EPISODE,
    TOPIC_ITERATION,
    TOPIC_LOG,
];

/// One channel: the SDK's raw channel (typed messages are encoded by [`Sink::write`], so that a
/// message replayed from an earlier file and a new one go to the same channel, with the same
/// sequence numbers), its schema, and how many messages went to it.
pub(crate) struct Counted {
    channel: Arc<RawChannel>,
    schema: Schema,
    encoding: String,
    count: u64,
}

fn counted<T: Encode>(ctx: &Arc<Context>, topic: &str) -> Result<Counted, foxglove::FoxgloveError> {
    let schema = T::get_schema().ok_or_else(|| {
        foxglove::FoxgloveError::ValueError(format!("no schema for the messages of {topic}"))
    })?;
    let encoding = T::get_message_encoding();
    let channel = ctx
        .channel_builder(topic)
        .message_encoding(encoding.clone())
        .schema(schema.clone())
        .build_raw()?;
    Ok(Counted {
        channel,
        schema,
        encoding,
        count: 0,
    })
}

/// The channels of a log, one per topic, in the order of [`TOPICS`].
pub(crate) struct Channels(Vec<Counted>);

impl Channels {
    /// `packed_steps`: `/rl/step` carries [`Steps`] (one per episode), else [`Step`] (one per
    /// step, the first format).
    fn new(ctx: &Arc<Context>, packed_steps: bool) -> Result<Self, foxglove::FoxgloveError> {
        Ok(Channels(vec![
            counted::<FrameTransforms>(ctx, TOPIC_TRANSFORMS)?,
            counted::<SceneUpdate>(ctx, TOPIC_SCENE)?,
            counted::<JointStates>(ctx, TOPIC_JOINTS)?,
            if packed_steps {
                counted::<Steps>(ctx, TOPIC_STEP)?
            } else {
                counted::<Step>(ctx, TOPIC_STEP)?
            },
            counted::<Episode>(ctx, TOPIC_EPISODE)?,
            counted::<Iteration>(ctx, TOPIC_ITERATION)?,
            counted::<Log>(ctx, TOPIC_LOG)?,
        ]))
    }
}

/// Messages that can be written, each to its own topic.
pub(crate) trait Message: Encode + Sized {
    /// Index of the message's topic in [`TOPICS`].
    const TOPIC: usize;
}

macro_rules! message {
    ($t:ty, $i:expr) => {
        impl Message for $t {
            const TOPIC: usize = $i;
        }
    };
}
message!(FrameTransforms, 0);
message!(SceneUpdate, 1);
message!(JointStates, 2);
message!(Step, 3);
message!(Steps, 3);
message!(Episode, 4);
message!(Iteration, 5);
message!(Log, 6);

/// What [`Sink::finish`] wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct SinkStats {
    /// Size of the final file.
    pub bytes: u64,
    /// Messages per topic (topics never written included, with 0).
    pub messages: BTreeMap<String, u64>,
    /// Log time of the first and last message (0, 0 if none).
    pub time_range_ns: (u64, u64),
}

/// One MCAP file being written.
pub struct Sink {
    ctx: Arc<Context>,
    writer: Option<McapWriterHandle<Tracked>>,
    /// The first I/O error of the stream under the SDK's writer (the SDK only logs errors of
    /// single messages, so they are checked here at every chunk boundary and at the end).
    failed: Arc<Mutex<Option<io::Error>>>,
    /// A second handle on the `.partial` file, to sync it and read its length.
    sync_file: File,
    /// A sync point was taken: keep the `.partial` file whatever happens.
    keep_partial: bool,
    partial: PathBuf,
    path: PathBuf,
    ch: Channels,
    /// Encoding buffer, reused for every message.
    buf: Vec<u8>,
    /// Latest time stamped so far.
    last_ns: u64,
    first_ns: Option<u64>,
}

impl Sink {
    /// Creates `<path>.partial` (truncating a stale one), writes the header, the `config`
    /// metadata record and, if given, the `log_format` record (whose presence makes
    /// `/rl/step` carry [`Steps`]). `start_ns` is the time reported by [`Self::last_ns`] until
    /// a message is written. On error nothing is left behind.
    pub fn create(
        path: &Path,
        compress: bool,
        metadata: &BTreeMap<String, String>,
        format: Option<&BTreeMap<String, String>>,
        start_ns: u64,
    ) -> Result<Self, LogError> {
        let path = path.to_path_buf();
        let partial =
            partial_path(&path).ok_or_else(|| LogError::BadPath { path: path.clone() })?;
        let file = File::create(&partial).map_err(|source| LogError::Io {
            action: "create",
            path: partial.clone(),
            source,
        })?;
        let sync_file = match file.try_clone() {
            Ok(f) => f,
            Err(source) => {
                let _ = std::fs::remove_file(&partial);
                return Err(LogError::Io {
                    action: "open",
                    path: partial,
                    source,
                });
            }
        };
        let opts = McapWriteOptions::new()
            .compression(compress.then_some(mcap::Compression::Zstd))
            // Single-threaded compression: the trainer owns the cores, and the bytes are then
            // the same on every machine.
            .compression_threads(0)
            .library(concat!("offbpg-train ", env!("CARGO_PKG_VERSION")));
        let ctx = Context::new();
        let fail = |source| {
            let _ = std::fs::remove_file(&partial);
            LogError::Foxglove {
                path: partial.clone(),
                source,
            }
        };
        let failed = Arc::new(Mutex::new(None));
        let stream = Tracked {
            inner: BufWriter::new(file),
            failed: failed.clone(),
        };
        let writer = ctx
            .mcap_writer_with_options(opts)
            .create(stream)
            .map_err(fail)?;
        if let Err(e) = writer.write_metadata(CONFIG_METADATA, metadata.clone()) {
            drop(writer);
            return Err(fail(e));
        }
        if let Some(format) = format {
            if let Err(e) = writer.write_metadata(crate::FORMAT_METADATA, format.clone()) {
                drop(writer);
                return Err(fail(e));
            }
        }
        let ch = match Channels::new(&ctx, format.is_some()) {
            Ok(ch) => ch,
            Err(e) => {
                drop(writer);
                return Err(fail(e));
            }
        };
        Ok(Self {
            ctx,
            writer: Some(writer),
            failed,
            sync_file,
            keep_partial: false,
            partial,
            path,
            ch,
            buf: Vec::new(),
            last_ns: start_ns,
            first_ns: None,
        })
    }

    /// The SDK context the channels live in (a live server attaches here).
    pub fn context(&self) -> &Arc<Context> {
        &self.ctx
    }

    /// The final path (written by [`Self::finish`]).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The file being written until [`Self::finish`].
    pub fn partial_path(&self) -> &Path {
        &self.partial
    }

    /// Ends the current chunk and hands everything written so far to the OS (without
    /// syncing). Ending chunks at fixed points keeps the bytes independent of when
    /// [`Self::sync_point`] is called.
    pub fn end_chunk(&mut self) -> Result<(), LogError> {
        self.check_stream()?;
        let w = self
            .writer
            .as_ref()
            .expect("writer present until finish or drop");
        // The SDK's flush ends the open chunk (its records and message indexes are written
        // whole) and flushes the stream under it.
        let flushed = w.flush();
        self.check_stream()?;
        flushed.map_err(|source| LogError::Foxglove {
            path: self.partial.clone(),
            source,
        })
    }

    /// The first I/O error the stream under the SDK's writer met, with the OS cause.
    fn check_stream(&self) -> Result<(), LogError> {
        match take_error(&self.failed) {
            Some(source) => Err(LogError::Io {
                action: "write",
                path: self.partial.clone(),
                source,
            }),
            None => Ok(()),
        }
    }

    /// Ends the current chunk and syncs the `.partial` file to disk. Returns its length: its
    /// first that many bytes are whole records (header, schemas, channels, metadata, chunks
    /// with their indexes) that [`crate::recover::close_prefix`] closes into a valid MCAP after
    /// a crash. From now on the `.partial` file is kept even if the sink is dropped unfinished.
    pub fn sync_point(&mut self) -> Result<u64, LogError> {
        self.end_chunk()?;
        let io = |action, source| LogError::Io {
            action,
            path: self.partial.clone(),
            source,
        };
        self.sync_file.sync_data().map_err(|e| io("sync", e))?;
        let len = self.sync_file.metadata().map_err(|e| io("stat", e))?.len();
        self.keep_partial = true;
        Ok(len)
    }

    /// Bytes handed to the OS so far (call after [`Self::end_chunk`] for a record boundary).
    pub fn written_len(&self) -> Result<u64, LogError> {
        self.sync_file
            .metadata()
            .map(|m| m.len())
            .map_err(|source| LogError::Io {
                action: "stat",
                path: self.partial.clone(),
                source,
            })
    }

    /// The files now live in folder `dir` (the folder they were in was renamed): the final
    /// rename, and any removal, use the new paths.
    pub fn relocate(&mut self, dir: &Path) {
        for p in [&mut self.path, &mut self.partial] {
            if let Some(name) = p.file_name() {
                *p = dir.join(name);
            }
        }
    }

    /// Latest time stamped so far (simulated ns).
    pub fn last_ns(&self) -> u64 {
        self.last_ns
    }

    /// Writes `msg` on its topic, stamped `ns` (log and publish time), to the file and to any
    /// live client subscribed to the topic.
    pub(crate) fn write<T: Message>(&mut self, ns: u64, msg: &T) {
        let mut buf = std::mem::take(&mut self.buf);
        buf.clear();
        // Encoding into a Vec cannot fail (it grows as needed).
        if msg.encode(&mut buf).is_ok() {
            self.write_raw(T::TOPIC, ns, &buf);
        }
        self.buf = buf;
    }

    /// Writes an encoded message on topic `TOPICS[topic]`, stamped `ns`.
    pub(crate) fn write_raw(&mut self, topic: usize, ns: u64, data: &[u8]) {
        let c = &mut self.ch.0[topic];
        c.channel
            .log_with_meta(data, PartialMetadata::with_log_time(ns));
        c.count += 1;
        self.first_ns.get_or_insert(ns);
        self.last_ns = self.last_ns.max(ns);
    }

    /// The topic index, schema and message encoding of every channel (see [`TOPICS`]).
    pub(crate) fn channel_schemas(&self) -> impl Iterator<Item = (usize, &Schema, &str)> {
        self.ch
            .0
            .iter()
            .enumerate()
            .map(|(i, c)| (i, &c.schema, c.encoding.as_str()))
    }

    /// Writes an MCAP metadata record.
    pub fn write_metadata(
        &mut self,
        name: &str,
        map: &BTreeMap<String, String>,
    ) -> Result<(), LogError> {
        let w = self
            .writer
            .as_ref()
            .expect("writer present until finish or drop");
        w.write_metadata(name, map.clone())
            .map_err(|source| LogError::Foxglove {
                path: self.partial.clone(),
                source,
            })
    }

    /// Writes the summary section, indexes and footer, flushes and syncs the file and renames it
    /// from `<path>.partial` to `<path>`. On error the partial file is removed.
    pub fn finish(mut self) -> Result<SinkStats, LogError> {
        let writer = self
            .writer
            .take()
            .expect("writer present until finish or drop");
        let partial = self.partial.clone();
        let io = |action, source| LogError::Io {
            action,
            path: partial.clone(),
            source,
        };
        let result = (|| {
            self.check_stream()?;
            let closed = writer.close();
            self.check_stream()?;
            let stream = closed.map_err(|source| LogError::Foxglove {
                path: partial.clone(),
                source,
            })?;
            let file = stream
                .inner
                .into_inner()
                .map_err(|e| io("flush", e.into_error()))?;
            file.sync_all().map_err(|e| io("sync", e))?;
            let bytes = file.metadata().map_err(|e| io("stat", e))?.len();
            drop(file);
            std::fs::rename(&partial, &self.path).map_err(|source| LogError::Io {
                action: "rename onto",
                path: self.path.clone(),
                source,
            })?;
            Ok(bytes)
        })();
        let bytes = match result {
            Ok(b) => b,
            Err(e) => {
                if !self.keep_partial {
                    let _ = std::fs::remove_file(&partial);
                }
                return Err(e);
            }
        };
        let messages = TOPICS
            .iter()
            .zip(&self.ch.0)
            .map(|(t, c)| (t.to_string(), c.count))
            .collect();
        Ok(SinkStats {
            bytes,
            messages,
            time_range_ns: self.first_ns.map_or((0, 0), |f| (f, self.last_ns)),
        })
    }
}

impl Drop for Sink {
    /// Not finished: discard the half-written `.partial` file, or keep it after a sync point.
    fn drop(&mut self) {
        if let Some(w) = self.writer.take() {
            // The SDK's handle closes the file as it goes (summary and footer, errors only
            // logged): whatever it appends lies past the last sync point, which is where
            // `close_prefix` cuts.
            drop(w);
            if !self.keep_partial {
                let _ = std::fs::remove_file(&self.partial);
            }
        }
    }
}

/// The stream under the SDK's MCAP writer: the buffered `.partial` file, remembering its first
/// I/O error (the SDK reports the errors of single messages only through `tracing`).
struct Tracked {
    inner: BufWriter<File>,
    failed: Arc<Mutex<Option<io::Error>>>,
}

impl Tracked {
    /// Records the first error (an interrupted call is retried by the caller, not an error) and
    /// hands the writer an equivalent one.
    fn note<T>(&self, r: io::Result<T>) -> io::Result<T> {
        r.map_err(|e| {
            if e.kind() == io::ErrorKind::Interrupted {
                return e;
            }
            let copy = match e.raw_os_error() {
                Some(code) => io::Error::from_raw_os_error(code),
                None => io::Error::new(e.kind(), e.to_string()),
            };
            let mut slot = self.failed.lock().unwrap_or_else(|p| p.into_inner());
            slot.get_or_insert(e);
            copy
        })
    }
}

impl Write for Tracked {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let r = self.inner.write(buf);
        self.note(r)
    }

    fn flush(&mut self) -> io::Result<()> {
        let r = self.inner.flush();
        self.note(r)
    }
}

impl Seek for Tracked {
    fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
        let r = self.inner.seek(pos);
        self.note(r)
    }
}

fn take_error(failed: &Mutex<Option<io::Error>>) -> Option<io::Error> {
    failed.lock().unwrap_or_else(|p| p.into_inner()).take()
}
