//! Closing the log of a run that died: keep the prefix recorded at its last sync point and end
//! it as a valid MCAP file.
//!
//! [`McapLogger::sync_point`](super::McapLogger::sync_point) returns a length at which the file
//! holds whole records only (header, schemas, channels, metadata, chunks with their message
//! indexes). [`close_prefix`] cuts the file there, appends a `DataEnd` record and a `Footer`
//! without a summary section, and moves it to its final name. Readers then scan the file from
//! the start (it has no index), which every MCAP reader supports; nothing needs more disk space
//! than the cut frees, so this works on a full disk too.

use std::fs::{self, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::Path;

use crate::error::LogError;

const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";
const OP_FOOTER: u8 = 0x02;
const OP_DATA_END: u8 = 0x0F;

fn io<'a>(action: &'static str, path: &'a Path) -> impl FnOnce(std::io::Error) -> LogError + 'a {
    move |source| LogError::Io {
        action,
        path: path.to_path_buf(),
        source,
    }
}

fn invalid(path: &Path, reason: String) -> LogError {
    malformed("recover", path, reason)
}

/// The file is not the MCAP it should be: an [`LogError::Io`] of kind `InvalidData`.
fn malformed(action: &'static str, path: &Path, reason: String) -> LogError {
    LogError::Io {
        action,
        path: path.to_path_buf(),
        source: std::io::Error::new(std::io::ErrorKind::InvalidData, reason),
    }
}

/// Check that the first `len` bytes of `file` are the MCAP magic followed by whole records.
fn check_prefix(file: &mut fs::File, path: &Path, len: u64) -> Result<(), LogError> {
    let size = file.metadata().map_err(io("stat", path))?.len();
    if size < len {
        return Err(invalid(
            path,
            format!("the file has {size} bytes, fewer than the {len} its checkpoint recorded"),
        ));
    }
    let mut magic = [0u8; 8];
    file.seek(SeekFrom::Start(0)).map_err(io("seek", path))?;
    file.read_exact(&mut magic).map_err(io("read", path))?;
    if &magic != MAGIC {
        return Err(invalid(
            path,
            "it does not start with the MCAP magic".into(),
        ));
    }
    let mut pos = 8u64;
    let mut head = [0u8; 9];
    while pos < len {
        file.seek(SeekFrom::Start(pos)).map_err(io("seek", path))?;
        file.read_exact(&mut head).map_err(io("read", path))?;
        let body = u64::from_le_bytes(head[1..9].try_into().expect("8 bytes"));
        pos = pos
            .checked_add(9)
            .and_then(|p| p.checked_add(body))
            .ok_or_else(|| invalid(path, format!("record at {pos} has length {body}")))?;
    }
    if pos != len {
        return Err(invalid(
            path,
            format!("byte {len} is not a record boundary (the record there ends at {pos})"),
        ));
    }
    Ok(())
}

/// Cut `src` to its first `len` bytes (a sync point), end it as a valid MCAP without a summary
/// section, sync it, and rename it to `dest` (which may be `src` itself). Returns the new size.
pub fn close_prefix(src: &Path, len: u64, dest: &Path) -> Result<u64, LogError> {
    let mut file = OpenOptions::new()
        .read(true)
        .write(true)
        .open(src)
        .map_err(io("open", src))?;
    check_prefix(&mut file, src, len)?;
    file.set_len(len).map_err(io("truncate", src))?;
    file.seek(SeekFrom::Start(len)).map_err(io("seek", src))?;
    let mut tail = Vec::with_capacity(9 + 4 + 9 + 20 + 8);
    tail.push(OP_DATA_END);
    tail.extend_from_slice(&4u64.to_le_bytes());
    tail.extend_from_slice(&0u32.to_le_bytes()); // data section CRC: not computed
    tail.push(OP_FOOTER);
    tail.extend_from_slice(&20u64.to_le_bytes());
    tail.extend_from_slice(&0u64.to_le_bytes()); // no summary section
    tail.extend_from_slice(&0u64.to_le_bytes()); // no summary offsets
    tail.extend_from_slice(&0u32.to_le_bytes()); // summary CRC: not computed
    tail.extend_from_slice(MAGIC);
    file.write_all(&tail).map_err(io("write", src))?;
    file.sync_all().map_err(io("sync", src))?;
    drop(file);
    if src != dest {
        fs::rename(src, dest).map_err(io("rename onto", dest))?;
    }
    Ok(len + tail.len() as u64)
}

/// The largest chunk a reader decompresses (the writer's chunks end at every update and are
/// a few MiB at most).
pub(crate) const MAX_CHUNK_BYTES: u64 = 1 << 30;

/// Refuses a chunk whose declared decompressed size is out of bounds before anything is
/// allocated for it (a corrupt size would otherwise ask for exabytes): at most
/// [`MAX_CHUNK_BYTES`], and at most 4096 times its compressed size when compressed.
pub(crate) fn check_chunk_size(
    compression: &str,
    uncompressed: u64,
    compressed: u64,
) -> Result<(), String> {
    let ratio_ok = compression.is_empty() || uncompressed <= compressed.saturating_mul(4096);
    if uncompressed > MAX_CHUNK_BYTES || !ratio_ok {
        return Err(format!(
            "it declares {uncompressed} bytes decompressed from {compressed} ({compression:?}), \
             more than a chunk of this log can hold"
        ));
    }
    Ok(())
}

/// The records of a chunk: its data decompressed (into at most its declared size, after
/// [`check_chunk_size`]) and checked against its CRC, cut into records whose lengths are
/// checked against what is left. Every failure is a message naming what is wrong.
pub(crate) fn chunk_records<'a>(
    header: &mcap::records::ChunkHeader,
    data: &'a [u8],
) -> Result<Vec<mcap::records::Record<'static>>, String> {
    check_chunk_size(
        &header.compression,
        header.uncompressed_size,
        header.compressed_size,
    )?;
    let bytes: std::borrow::Cow<'a, [u8]> = match header.compression.as_str() {
        "" => data.into(),
        "zstd" => zstd::bulk::decompress(data, header.uncompressed_size as usize)
            .map_err(|e| format!("its zstd data does not decompress ({e})"))?
            .into(),
        other => {
            return Err(format!(
                "it is compressed with {other:?}, which is not read here"
            ))
        }
    };
    if bytes.len() as u64 != header.uncompressed_size {
        return Err(format!(
            "it holds {} bytes decompressed, not the {} it declares",
            bytes.len(),
            header.uncompressed_size
        ));
    }
    if header.uncompressed_crc != 0 && crc32fast::hash(&bytes) != header.uncompressed_crc {
        return Err("its CRC does not match its data".into());
    }
    let mut out = Vec::new();
    let mut rest: &[u8] = &bytes;
    let mut at = 0usize;
    while !rest.is_empty() {
        if rest.len() < 9 {
            return Err(format!("its record at byte {at} of its data is cut short"));
        }
        let op = rest[0];
        let mut len = [0u8; 8];
        len.copy_from_slice(&rest[1..9]);
        let len = u64::from_le_bytes(len);
        if len > (rest.len() - 9) as u64 {
            return Err(format!(
                "its record at byte {at} of its data claims {len} bytes, more than the chunk holds"
            ));
        }
        let body = &rest[9..9 + len as usize];
        let rec = mcap::parse_record(op, body)
            .map_err(|e| format!("its record at byte {at} of its data is malformed ({e})"))?;
        out.push(rec.into_owned());
        at += 9 + len as usize;
        rest = &rest[9 + len as usize..];
    }
    Ok(out)
}

/// What [`read_log`] hands its visitor, in file order.
pub(crate) enum Item<'a> {
    /// A metadata record.
    Metadata(mcap::records::Metadata),
    /// A message on channel `channel`.
    Message {
        /// The channel the message is on.
        channel: &'a LogChannel,
        /// Its log time.
        log_time: u64,
        /// Its encoded payload.
        data: &'a [u8],
    },
    /// The end of a chunk; `last` for the file's last chunk.
    ChunkEnd {
        /// No chunk follows.
        last: bool,
    },
}

/// A channel of a log being read, with its schema.
pub(crate) struct LogChannel {
    /// The topic.
    pub topic: String,
    /// The message encoding.
    pub message_encoding: String,
    /// Schema name, encoding and data (`None`: no schema).
    pub schema: Option<(String, String, Vec<u8>)>,
}

/// How a log read by [`read_log`] ended.
pub(crate) struct LogEnd {
    /// Offset of its `DataEnd` record: the length of everything before the summary.
    pub data_len: u64,
}

/// Reads the MCAP file `path` record by record (one chunk in memory at a time) up to its
/// `DataEnd` record, handing metadata, messages (with their channel) and chunk ends to `visit`
/// in file order.
pub(crate) fn read_log(
    path: &Path,
    mut visit: impl FnMut(Item<'_>) -> Result<(), LogError>,
) -> Result<LogEnd, LogError> {
    use mcap::records::Record;
    use std::collections::HashMap;
    // Read for resuming a log and for drawing one, not only for recovering it.
    let bad = |reason: String| malformed("read", path, reason);
    let file = fs::File::open(path).map_err(io("open", path))?;
    let size = file.metadata().map_err(io("stat", path))?.len();
    let mut r = std::io::BufReader::with_capacity(1 << 20, file);
    let mut magic = [0u8; 8];
    r.read_exact(&mut magic).map_err(|e| match e.kind() {
        std::io::ErrorKind::UnexpectedEof => {
            bad(format!("it has {size} bytes, too few for an MCAP file"))
        }
        _ => io("read", path)(e),
    })?;
    if &magic != MAGIC {
        return Err(bad("it does not start with the MCAP magic".into()));
    }
    let mut schemas: HashMap<u16, (String, String, Vec<u8>)> = HashMap::new();
    let mut channels: HashMap<u16, LogChannel> = HashMap::new();
    // A chunk's end is reported when the next record shows whether another chunk follows.
    let mut chunk_open = false;
    let mut pos = 8u64;
    let mut body = Vec::new();
    loop {
        let mut head = [0u8; 9];
        r.read_exact(&mut head).map_err(|e| {
            bad(format!(
                "it ends at byte {pos} without a DataEnd record ({e})"
            ))
        })?;
        let op = head[0];
        let len = u64::from_le_bytes(head[1..9].try_into().expect("8 bytes"));
        if len > size.saturating_sub(pos + 9) {
            return Err(bad(format!("the record at byte {pos} claims {len} bytes")));
        }
        body.resize(len as usize, 0);
        r.read_exact(&mut body).map_err(io("read", path))?;
        let record = mcap::parse_record(op, &body)
            .map_err(|e| bad(format!("the record at byte {pos} is malformed: {e}")))?;
        if chunk_open
            && matches!(
                record,
                Record::Chunk { .. } | Record::DataEnd(_) | Record::Footer(_) | Record::Metadata(_)
            )
        {
            chunk_open = false;
            let last = matches!(record, Record::DataEnd(_) | Record::Footer(_));
            visit(Item::ChunkEnd { last })?;
        }
        let mut inner = |rec: Record<'_>| -> Result<(), LogError> {
            match rec {
                Record::Schema { header, data } => {
                    schemas.insert(header.id, (header.name, header.encoding, data.into_owned()));
                }
                Record::Channel(c) => {
                    let schema = match c.schema_id {
                        0 => None,
                        id => Some(schemas.get(&id).cloned().ok_or_else(|| {
                            bad(format!("channel {} refers to unknown schema {id}", c.topic))
                        })?),
                    };
                    channels.insert(
                        c.id,
                        LogChannel {
                            topic: c.topic,
                            message_encoding: c.message_encoding,
                            schema,
                        },
                    );
                }
                Record::Message { header, data } => {
                    let channel = channels.get(&header.channel_id).ok_or_else(|| {
                        bad(format!(
                            "a message is on unknown channel {}",
                            header.channel_id
                        ))
                    })?;
                    visit(Item::Message {
                        channel,
                        log_time: header.log_time,
                        data: &data,
                    })?;
                }
                Record::Metadata(m) => visit(Item::Metadata(m))?,
                _ => {}
            }
            Ok(())
        };
        match record {
            Record::Chunk { header, data } => {
                let records = chunk_records(&header, &data)
                    .map_err(|e| bad(format!("the chunk at byte {pos} is unreadable: {e}")))?;
                for rec in records {
                    inner(rec)?;
                }
                chunk_open = true;
            }
            Record::DataEnd(_) => return Ok(LogEnd { data_len: pos }),
            Record::Footer(_) => {
                return Err(bad(format!(
                    "it has a footer at byte {pos} but no DataEnd record"
                )))
            }
            other => inner(other)?,
        }
        pos += 9 + len;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{EpisodeSummary, McapLogConfig, McapLogger, Scene, TOPIC_EPISODE};

    fn episode(logger: &mut McapLogger, e: u64) {
        logger.begin_episode(e, &Scene::default(), None).unwrap();
        logger
            .end_episode(&EpisodeSummary {
                episode: e,
                iteration: 0,
                ret: e as f64,
                length: 3,
                terminated: false,
                truncated: true,
                diverged: false,
                active_pick: false,
            })
            .unwrap();
    }

    fn episodes(bytes: &[u8]) -> Vec<u64> {
        mcap::MessageStream::new(bytes)
            .unwrap()
            .map(|m| m.unwrap())
            .filter(|m| m.channel.topic == TOPIC_EPISODE)
            .map(|m| {
                crate::tests::decode(TOPIC_EPISODE, &m.data)["episode"]
                    .as_u64()
                    .unwrap()
            })
            .collect()
    }

    fn scratch(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("offbpg-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn summaries_only() -> McapLogConfig {
        let mut cfg = McapLogConfig::new(20_000_000);
        cfg.log_every = 1000;
        cfg
    }

    #[test]
    fn the_file_on_disk_at_a_sync_point_closes_into_the_episodes_before_it() {
        let dir = scratch("recover-disk");
        let path = dir.join("episodes.mcap");
        let mut logger = McapLogger::create(&path, summaries_only()).unwrap();
        let mut marks = Vec::new();
        for e in 0..9 {
            episode(&mut logger, e);
            if e % 3 == 2 {
                let len = logger.sync_point().unwrap();
                // What a kill -9 leaves from here on: the file exactly as it is now.
                let copy = dir.join(format!("killed-{e}.partial"));
                fs::copy(logger.partial_path(), &copy).unwrap();
                assert_eq!(fs::metadata(&copy).unwrap().len(), len);
                marks.push((e, copy, len));
            }
        }
        for (e, copy, len) in marks {
            let closed = dir.join(format!("closed-{e}.mcap"));
            close_prefix(&copy, len, &closed).unwrap();
            let bytes = fs::read(&closed).unwrap();
            assert_eq!(episodes(&bytes), (0..=e).collect::<Vec<_>>());
        }
        logger.finish().unwrap();
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_bytes_do_not_depend_on_when_sync_points_are_taken() {
        let dir = scratch("recover-bytes");
        let write = |name: &str, sync_every: u64| {
            let path = dir.join(name);
            let mut logger = McapLogger::create(&path, summaries_only()).unwrap();
            for e in 0..8 {
                episode(&mut logger, e);
                if e % 2 == 1 {
                    if (e / 2) % sync_every == 0 {
                        logger.sync_point().unwrap();
                    } else {
                        logger.end_chunk().unwrap();
                    }
                }
            }
            logger.finish().unwrap();
            fs::read(&path).unwrap()
        };
        let every = write("every.mcap", 1);
        let some = write("some.mcap", 3);
        assert_eq!(every, some);
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_dropped_log_closes_at_its_last_sync_point() {
        let dir = scratch("recover");
        let path = dir.join("episodes.mcap");
        let mut logger = McapLogger::create(&path, summaries_only()).unwrap();
        for e in 0..3 {
            episode(&mut logger, e);
        }
        let len = logger.sync_point().unwrap();
        for e in 3..6 {
            episode(&mut logger, e);
        }
        let partial = logger.partial_path().to_path_buf();
        drop(logger); // an error: the file is kept, whatever follows the sync point
        assert!(
            partial.exists(),
            "the partial file is kept after a sync point"
        );
        // a length that is not a record boundary is refused, and nothing is changed
        assert!(close_prefix(&partial, len - 1, &path).is_err());
        assert!(!path.exists());
        close_prefix(&partial, len, &path).unwrap();
        assert!(!partial.exists());
        let bytes = fs::read(&path).unwrap();
        assert_eq!(episodes(&bytes), vec![0, 1, 2]);
        fs::remove_dir_all(&dir).unwrap();
    }
}
