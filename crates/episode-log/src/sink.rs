//! The file's lifecycle: one MCAP file written as `<path>.partial`, its schemas and channels,
//! messages stamped and counted per channel, and the final rename.
//!
//! The sink knows nothing about episodes: [`crate::McapLogger`] decides what is written when.
//! A sink dropped without [`Sink::finish`] (an error, a panic) removes its `.partial` file,
//! unless [`Sink::sync_point`] was called: from then on the `.partial` file is kept, because
//! its first `sync_point` bytes are a valid MCAP prefix that [`crate::recover::close_prefix`]
//! turns into a readable log (a crash-safe run records that length in its checkpoint).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Metadata};
use mcap::{WriteOptions, Writer};
use serde::Serialize;

use crate::error::LogError;
use crate::schemas;
use crate::{
    CONFIG_METADATA, TOPIC_EPISODE, TOPIC_ITERATION, TOPIC_LOG, TOPIC_SCENE, TOPIC_STEP,
    TOPIC_TRANSFORMS,
};

/// `<path>.partial`, next to `path`.
pub fn partial_path(path: &Path) -> Option<PathBuf> {
    let name = path.file_name()?;
    let mut partial = name.to_os_string();
    partial.push(".partial");
    Some(path.with_file_name(partial))
}

/// The channels of a log.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Topic {
    /// `/sim/transforms`.
    Transforms,
    /// `/sim/scene`.
    Scene,
    /// `/rl/step`.
    Step,
    /// `/rl/episode`.
    Episode,
    /// `/train/iteration`.
    Iteration,
    /// `/log`.
    Log,
}

#[derive(Clone, Copy, Debug)]
struct Channel {
    id: u16,
    topic: &'static str,
    seq: u32,
    count: u64,
}

struct Channels {
    transforms: Channel,
    scene: Channel,
    step: Channel,
    episode: Channel,
    iteration: Channel,
    log: Channel,
}

impl Channels {
    fn all(&self) -> [&Channel; 6] {
        [
            &self.transforms,
            &self.scene,
            &self.step,
            &self.episode,
            &self.iteration,
            &self.log,
        ]
    }

    fn get(&mut self, topic: Topic) -> &mut Channel {
        match topic {
            Topic::Transforms => &mut self.transforms,
            Topic::Scene => &mut self.scene,
            Topic::Step => &mut self.step,
            Topic::Episode => &mut self.episode,
            Topic::Iteration => &mut self.iteration,
            Topic::Log => &mut self.log,
        }
    }
}

/// What [`Sink::finish`] wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct SinkStats {
    /// Size of the final file.
    pub bytes: u64,
    /// Messages per topic.
    pub messages: BTreeMap<String, u64>,
    /// Log time of the first and last message (0, 0 if none).
    pub time_range_ns: (u64, u64),
}

/// One MCAP file being written.
pub struct Sink {
    writer: Option<Writer<BufWriter<File>>>,
    /// A second handle on the `.partial` file, to sync it and read its length.
    sync_file: File,
    /// A sync point was taken: keep the `.partial` file whatever happens.
    keep_partial: bool,
    partial: PathBuf,
    path: PathBuf,
    ch: Channels,
    buf: Vec<u8>,
    /// Latest time stamped so far.
    last_ns: u64,
    first_ns: Option<u64>,
}

impl Sink {
    /// Creates `<path>.partial` (truncating a stale one), writes the header, schemas, channels
    /// and the `config` metadata record. `start_ns` is the time reported by [`Self::last_ns`]
    /// until a message is written. On error nothing is left behind.
    pub fn create(
        path: &Path,
        compress: bool,
        metadata: &BTreeMap<String, String>,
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
        let opts = WriteOptions::new()
            .compression(compress.then_some(mcap::Compression::Zstd))
            // Single-threaded compression: the trainer owns the cores, and the bytes are then
            // the same on every machine.
            .compression_threads(0)
            .library(concat!("offbpg-train ", env!("CARGO_PKG_VERSION")));
        let mcap_err = |source| LogError::Mcap {
            path: partial.clone(),
            source,
        };
        let setup = || {
            let mut writer = opts.create(BufWriter::new(file)).map_err(mcap_err)?;
            let channel = |w: &mut Writer<_>, topic: &'static str, schema: serde_json::Value| {
                let name = schema["title"].as_str().unwrap_or(topic).to_string();
                let data = serde_json::to_vec(&schema)
                    .map_err(|source| LogError::Json { topic, source })?;
                let sid = w.add_schema(&name, "jsonschema", &data).map_err(mcap_err)?;
                let id = w
                    .add_channel(sid, topic, "json", &BTreeMap::new())
                    .map_err(mcap_err)?;
                Ok::<_, LogError>(Channel {
                    id,
                    topic,
                    seq: 0,
                    count: 0,
                })
            };
            let ch = Channels {
                transforms: channel(&mut writer, TOPIC_TRANSFORMS, schemas::frame_transforms())?,
                scene: channel(&mut writer, TOPIC_SCENE, schemas::scene_update())?,
                step: channel(&mut writer, TOPIC_STEP, schemas::step())?,
                episode: channel(&mut writer, TOPIC_EPISODE, schemas::episode())?,
                iteration: channel(&mut writer, TOPIC_ITERATION, schemas::iteration())?,
                log: channel(&mut writer, TOPIC_LOG, schemas::log())?,
            };
            writer
                .write_metadata(&Metadata {
                    name: CONFIG_METADATA.to_string(),
                    metadata: metadata.clone(),
                })
                .map_err(mcap_err)?;
            Ok::<_, LogError>((writer, ch))
        };
        let (writer, ch) = match setup() {
            Ok(x) => x,
            Err(e) => {
                // The writer (if any) was dropped inside `setup`; discard what it left.
                let _ = std::fs::remove_file(&partial);
                return Err(e);
            }
        };
        Ok(Self {
            writer: Some(writer),
            sync_file,
            keep_partial: false,
            partial,
            path,
            ch,
            buf: Vec::with_capacity(4096),
            last_ns: start_ns,
            first_ns: None,
        })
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
        let w = self
            .writer
            .as_mut()
            .expect("writer present until finish or drop");
        w.flush().map_err(|source| LogError::Mcap {
            path: self.partial.clone(),
            source,
        })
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

    /// Writes `msg` as JSON on `topic`, stamped `ns` (log and publish time).
    pub fn write_json<T: Serialize>(
        &mut self,
        topic: Topic,
        ns: u64,
        msg: &T,
    ) -> Result<(), LogError> {
        let ch = self.ch.get(topic);
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, msg).map_err(|source| LogError::Json {
            topic: ch.topic,
            source,
        })?;
        let header = MessageHeader {
            channel_id: ch.id,
            sequence: ch.seq,
            log_time: ns,
            publish_time: ns,
        };
        let w = self
            .writer
            .as_mut()
            .expect("writer present until finish or drop");
        w.write_to_known_channel(&header, &self.buf)
            .map_err(|source| LogError::Mcap {
                path: self.partial.clone(),
                source,
            })?;
        ch.seq = ch.seq.wrapping_add(1);
        ch.count += 1;
        self.first_ns.get_or_insert(ns);
        self.last_ns = self.last_ns.max(ns);
        Ok(())
    }

    /// Writes an MCAP metadata record.
    pub fn write_metadata(
        &mut self,
        name: &str,
        map: &BTreeMap<String, String>,
    ) -> Result<(), LogError> {
        let w = self
            .writer
            .as_mut()
            .expect("writer present until finish or drop");
        w.write_metadata(&Metadata {
            name: name.to_string(),
            metadata: map.clone(),
        })
        .map_err(|source| LogError::Mcap {
            path: self.partial.clone(),
            source,
        })
    }

    /// Writes the summary section, indexes and footer, flushes and syncs the file and renames it
    /// from `<path>.partial` to `<path>`. On error the partial file is removed.
    pub fn finish(mut self) -> Result<SinkStats, LogError> {
        let mut writer = self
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
            writer.finish().map_err(|source| LogError::Mcap {
                path: partial.clone(),
                source,
            })?;
            let file = writer
                .into_inner()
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
        let messages = self
            .ch
            .all()
            .iter()
            .map(|c| (c.topic.to_string(), c.count))
            .collect();
        Ok(SinkStats {
            bytes,
            messages,
            time_range_ns: self.first_ns.map_or((0, 0), |f| (f, self.last_ns)),
        })
    }
}

impl Drop for Sink {
    /// Not finished: discard the half-written `.partial` file.
    fn drop(&mut self) {
        if let Some(w) = self.writer.take() {
            // `into_inner` hands back the stream without writing a summary.
            let mut inner = w.into_inner();
            let _ = inner.flush();
            drop(inner);
            if !self.keep_partial {
                let _ = std::fs::remove_file(&self.partial);
            }
        }
    }
}
