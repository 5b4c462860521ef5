//! The recorder: an MCAP file in the rosbag2 profile, written by its own thread.
//!
//! The control loop only serializes a message into a buffer taken from a pool and hands it to
//! the writer thread through a bounded channel with `try_send`: a slow disk can fill the
//! channel, and then the message is dropped and counted, but the tick never waits. The writer
//! runs as `SCHED_IDLE` (only on an otherwise idle CPU), so its compression and writes never
//! hold a CPU that the ticker or the loop wants. The pools are allocated when the recorder is
//! created: one buffer per queue slot of [`BUFFER_BYTES`] for the small messages (state,
//! reference, command, status), and [`LARGE_BUFFERS`] of [`LARGE_BUFFER_BYTES`] for the
//! channels of large ones (`/diagnostics`, `model`), kept as a reserve; the writer hands each
//! buffer back to its pool after writing, and a message takes a handed-back (warm) buffer
//! before one from the reserve (a FIFO over all 8192 made every message touch a cold buffer:
//! +13% tick p99 in a benchmark). So recording never allocates per message: when the writer is starved
//! and every buffer of a pool is queued, the message is dropped and counted like a full queue.
//! (Only a message larger than its buffer grows it, once; the grown buffer is kept.)
//!
//! The writer finishes a chunk and flushes it to the file every `flush_period`, so a process
//! killed with SIGKILL leaves every chunk up to the last flush readable
//! ([`super::reader::Bag::open`] recovers them). A normal end (drop or [`Recorder::finish`])
//! writes the summary, the indexes and the `rosbag2` metadata record, as `ros2 bag record`
//! does.

use super::schema::MsgType;
use super::RecordError;
use mcap::records::{MessageHeader, Metadata};
use mcap::{Compression, WriteOptions, Writer};
use serde::Serialize;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TryRecvError, TrySendError};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How often the writer thread drains the queue (5 ms: 15 messages at 1 kHz with three topics,
/// far below the queue's capacity).
const POLL: Duration = Duration::from_millis(5);

/// The initial capacity of each pooled buffer (bytes): a command or status message of the
/// shipped examples is 100-300 bytes; a model message grows its buffer once.
pub const BUFFER_BYTES: usize = 512;

/// Buffers of the pool for large messages (`/diagnostics` once a second, `model` per refit).
pub const LARGE_BUFFERS: usize = 64;

/// The initial capacity of each large buffer (bytes): a diagnostics array of the controller is
/// about 1-2 KiB, a model of the shipped examples under 16 KiB.
pub const LARGE_BUFFER_BYTES: usize = 16 * 1024;

/// The CDR encapsulation header of little-endian plain CDR (`CDR_LE`), as rmw writes it.
pub const CDR_LE_HEADER: [u8; 4] = [0, 1, 0, 0];

/// The QoS a channel was offered with, as rosbag2 stores it (`offered_qos_profiles`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct QosDesc {
    /// Reliable (else best effort).
    pub reliable: bool,
    /// Transient local (else volatile).
    pub transient_local: bool,
    /// History depth (keep last).
    pub depth: usize,
}

impl QosDesc {
    /// The rosbag2 (Jazzy, metadata version 9) YAML of a one-profile list: policy names as
    /// strings, infinite durations as `RMW_DURATION_INFINITE`.
    pub fn yaml(&self) -> String {
        let inf = "\n    sec: 9223372036\n    nsec: 854775807";
        format!(
            "- history: keep_last\n  depth: {}\n  reliability: {}\n  durability: {}\n  deadline:{inf}\n  lifespan:{inf}\n  liveliness: automatic\n  liveliness_lease_duration:{inf}\n  avoid_ros_namespace_conventions: false",
            self.depth,
            if self.reliable { "reliable" } else { "best_effort" },
            if self.transient_local { "transient_local" } else { "volatile" },
        )
    }
}

/// One channel of a recording.
#[derive(Clone, Debug)]
pub struct ChannelSpec {
    /// Fully qualified topic name (`/knr/state`).
    pub topic: String,
    /// Message type.
    pub msg: MsgType,
    /// Offered QoS.
    pub qos: QosDesc,
}

/// Settings of a recording.
#[derive(Clone, Debug)]
pub struct RecorderOptions {
    /// The `.mcap` file (created or truncated), or, for a path that does not end in `.mcap`, a
    /// rosbag2 directory: `DIR/metadata.yaml` beside `DIR/<name>_0.mcap`, `_1.mcap`, ...
    /// (split or not), as `ros2 bag record -o DIR -s mcap` writes it.
    pub path: PathBuf,
    /// The channels, in id order.
    pub channels: Vec<ChannelSpec>,
    /// Messages the channel to the writer holds (default 8192): at 1 kHz with four topics a
    /// two-second stall of the disk. As many buffers of [`BUFFER_BYTES`] are allocated up
    /// front (4 MiB at the default).
    pub queue: usize,
    /// Finish and flush a chunk at least this often (default 1 s): what a SIGKILL can lose.
    pub flush_period: Duration,
    /// Extra MCAP metadata records written at the start of every file (name -> key/values),
    /// e.g. `knr` with the parameters.
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Split into `<stem>_0.mcap`, `<stem>_1.mcap`, ... like `ros2 bag record
    /// --max-bag-size/--max-bag-duration`; each file is complete on its own. Default: one file.
    pub split: Split,
}

/// When to start the next file: a duration split by the messages' log times, a size split at
/// a chunk flush (about once a second).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Split {
    /// At this file size (bytes).
    pub max_bytes: Option<u64>,
    /// At this much log time in one file (s).
    pub max_duration_s: Option<f64>,
}

impl Split {
    /// Whether any limit is set.
    pub fn enabled(&self) -> bool {
        self.max_bytes.is_some() || self.max_duration_s.is_some()
    }
}

impl RecorderOptions {
    /// Defaults for `path` and `channels`.
    pub fn new(path: impl Into<PathBuf>, channels: Vec<ChannelSpec>) -> Self {
        Self {
            path: path.into(),
            channels,
            queue: 8192,
            flush_period: Duration::from_secs(1),
            metadata: BTreeMap::new(),
            split: Split::default(),
        }
    }
}

/// A channel of a [`Recorder`] (index into [`RecorderOptions::channels`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ChannelId(pub usize);

/// What a finished recording holds.
#[derive(Clone, Debug, Default, Serialize, serde::Deserialize, PartialEq)]
pub struct RecordStats {
    /// The file.
    pub path: String,
    /// Messages written per topic.
    pub messages: BTreeMap<String, u64>,
    /// Messages dropped because the writer was behind (the channel was full) or had failed.
    pub dropped: u64,
    /// Chunks written.
    pub chunks: u64,
    /// File size (bytes).
    pub bytes: u64,
    /// The first write error, if any (the rest of the run was then dropped).
    pub error: Option<String>,
    /// The files written (one unless splitting).
    #[serde(default)]
    pub files: Vec<String>,
}

struct Item {
    channel: u16,
    /// From the large pool.
    large: bool,
    sequence: u32,
    log_time: u64,
    publish_time: u64,
    data: Vec<u8>,
}

/// Records messages into an MCAP file off the caller's thread (see the module docs).
pub struct Recorder {
    tx: Option<SyncSender<Item>>,
    pool: Receiver<Vec<u8>>,
    large_pool: Receiver<Vec<u8>>,
    /// Per channel: whether its messages take large buffers.
    large: Vec<bool>,
    sequences: Vec<u32>,
    /// The buffer of the last dropped message, reused for the next one.
    spare: [Option<Vec<u8>>; 2],
    /// The buffers not yet in use (small, large). A message takes a buffer the writer handed
    /// back first (recently used, so in cache), from here only when none is back: the buffers
    /// in circulation stay few and warm, and the reserve covers a writer that falls behind.
    reserve: [Vec<Vec<u8>>; 2],
    dropped: Arc<AtomicU64>,
    thread: Option<JoinHandle<RecordStats>>,
    path: PathBuf,
}

impl Recorder {
    /// Create the file and write its header, schemas and channels; start the writer thread.
    pub fn create(opts: RecorderOptions) -> Result<Self, RecordError> {
        let path = opts.path.clone();
        let io = |e: std::io::Error| RecordError::Io(path.display().to_string(), e.to_string());
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        if is_bag_dir(&path) {
            // as `ros2 bag record -o DIR`: a directory of its own
            if path.exists() && std::fs::read_dir(&path).map_err(io)?.next().is_some() {
                return Err(RecordError::Io(
                    path.display().to_string(),
                    "the bag directory exists and is not empty".into(),
                ));
            }
            std::fs::create_dir_all(&path).map_err(io)?;
        }
        let first = FileWriter::open(
            &split_path(&path, opts.split.enabled().then_some(0)),
            &opts.channels,
            &opts.metadata,
        )?;
        let (tx, rx) = std::sync::mpsc::sync_channel::<Item>(opts.queue.max(1));
        let (pool_tx, pool) = std::sync::mpsc::sync_channel::<Vec<u8>>(opts.queue.max(1));
        let small: Vec<Vec<u8>> = (0..opts.queue.max(1))
            .map(|_| Vec::with_capacity(BUFFER_BYTES))
            .collect();
        let (large_tx, large_pool) = std::sync::mpsc::sync_channel::<Vec<u8>>(LARGE_BUFFERS);
        let big: Vec<Vec<u8>> = (0..LARGE_BUFFERS)
            .map(|_| Vec::with_capacity(LARGE_BUFFER_BYTES))
            .collect();
        let large = opts
            .channels
            .iter()
            .map(|c| {
                matches!(
                    c.msg,
                    MsgType::DiagnosticArray | MsgType::KoopmanModel | MsgType::ParameterEvent
                )
            })
            .collect();
        let dropped = Arc::new(AtomicU64::new(0));
        let d2 = dropped.clone();
        let o2 = opts.clone();
        let p2 = path.clone();
        let thread = std::thread::Builder::new()
            .name("knr-record".into())
            .spawn(move || write_loop(first, rx, [pool_tx, large_tx], d2, o2, p2))
            .map_err(io)?;
        Ok(Self {
            tx: Some(tx),
            pool,
            large_pool,
            large,
            sequences: vec![0; opts.channels.len()],
            spare: [None, None],
            reserve: [small, big],
            dropped,
            thread: Some(thread),
            path,
        })
    }

    /// Record `msg` on `channel` with `log_time` (receive or publish time, ns since the epoch)
    /// and `publish_time` (the message's own time where it has one, else `log_time`). Never
    /// blocks; returns false when the message was dropped (counted in [`Recorder::dropped`]).
    pub fn record<T: Serialize>(
        &mut self,
        channel: ChannelId,
        log_time: u64,
        publish_time: u64,
        msg: &T,
    ) -> bool {
        let Some(tx) = &self.tx else { return false };
        // every buffer queued (a starved writer): drop rather than allocate
        let large = self.large[channel.0];
        let pool = if large { &self.large_pool } else { &self.pool };
        let spare = &mut self.spare[large as usize];
        let reserve = &mut self.reserve[large as usize];
        let Some(mut data) = spare
            .take()
            .or_else(|| pool.try_recv().ok())
            .or_else(|| reserve.pop())
        else {
            self.dropped.fetch_add(1, Ordering::Relaxed);
            return false;
        };
        data.clear();
        data.extend_from_slice(&CDR_LE_HEADER);
        if cdr_encoding::to_writer::<T, byteorder::LittleEndian, _>(&mut data, msg).is_err() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
            self.spare[large as usize] = Some(data);
            return false;
        }
        let seq = &mut self.sequences[channel.0];
        *seq = seq.wrapping_add(1);
        let item = Item {
            channel: channel.0 as u16,
            large,
            sequence: *seq,
            log_time,
            publish_time,
            data,
        };
        match tx.try_send(item) {
            Ok(()) => true,
            Err(TrySendError::Full(item)) | Err(TrySendError::Disconnected(item)) => {
                self.dropped.fetch_add(1, Ordering::Relaxed);
                self.spare[large as usize] = Some(item.data);
                false
            }
        }
    }

    /// Messages dropped so far.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Write everything queued, then the summary and indexes; close the file.
    pub fn finish(mut self) -> RecordStats {
        self.close()
    }

    fn close(&mut self) -> RecordStats {
        drop(self.tx.take());
        match self.thread.take().map(|t| t.join()) {
            Some(Ok(stats)) => stats,
            Some(Err(_)) => RecordStats {
                path: self.path.display().to_string(),
                error: Some("the writer thread panicked".into()),
                dropped: self.dropped(),
                ..Default::default()
            },
            None => RecordStats::default(),
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        if self.thread.is_some() {
            let _ = self.close();
        }
    }
}

/// Whether `path` names a rosbag2 directory (not a `.mcap` file).
pub(crate) fn is_bag_dir(path: &Path) -> bool {
    path.extension().is_none_or(|e| e != "mcap")
}

/// The `i`-th file of a recording: `run.mcap` itself (unsplit) or `run_<i>.mcap` beside it;
/// in a rosbag2 directory `DIR/<name of DIR>_<i>.mcap`, always numbered.
fn split_path(path: &Path, index: Option<usize>) -> PathBuf {
    if is_bag_dir(path) {
        let name = path
            .file_name()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "bag".into());
        return path.join(format!("{name}_{}.mcap", index.unwrap_or(0)));
    }
    match index {
        None => path.to_path_buf(),
        Some(i) => {
            let stem = path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "bag".into());
            path.with_file_name(format!("{stem}_{i}.mcap"))
        }
    }
}

/// One open MCAP file.
struct FileWriter {
    w: Writer<BufWriter<File>>,
    path: PathBuf,
    ids: Vec<u16>,
    counts: Vec<u64>,
    t_first: u64,
    t_last: u64,
    chunks: u64,
    dirty: bool,
}

impl FileWriter {
    /// Create the file: header, schemas, channels, metadata records.
    fn open(
        path: &Path,
        channels: &[ChannelSpec],
        metadata: &BTreeMap<String, BTreeMap<String, String>>,
    ) -> Result<Self, RecordError> {
        let io = |e: std::io::Error| RecordError::Io(path.display().to_string(), e.to_string());
        let mc = |e: mcap::McapError| RecordError::Mcap(path.display().to_string(), e.to_string());
        let file = File::create(path).map_err(io)?;
        let mut w = WriteOptions::new()
            .profile("ros2")
            .library(format!("knr {}", env!("CARGO_PKG_VERSION")))
            .compression(Some(Compression::Zstd))
            .compression_level(1)
            .compression_threads(0)
            .create(BufWriter::with_capacity(1 << 16, file))
            .map_err(mc)?;
        let mut schemas: BTreeMap<&str, u16> = BTreeMap::new();
        let mut ids = Vec::with_capacity(channels.len());
        for c in channels {
            let sid = match schemas.get(c.msg.name()) {
                Some(&id) => id,
                None => {
                    let id = w
                        .add_schema(c.msg.name(), "ros2msg", c.msg.definition().as_bytes())
                        .map_err(mc)?;
                    schemas.insert(c.msg.name(), id);
                    id
                }
            };
            let mut meta = BTreeMap::new();
            meta.insert("offered_qos_profiles".to_string(), c.qos.yaml());
            ids.push(w.add_channel(sid, &c.topic, "cdr", &meta).map_err(mc)?);
        }
        for (name, kv) in metadata {
            w.write_metadata(&Metadata {
                name: name.clone(),
                metadata: kv.clone(),
            })
            .map_err(mc)?;
        }
        Ok(Self {
            w,
            path: path.to_path_buf(),
            ids,
            counts: vec![0; channels.len()],
            t_first: u64::MAX,
            t_last: 0,
            chunks: 0,
            dirty: false,
        })
    }

    fn write(&mut self, item: &Item) -> Result<(), String> {
        let header = MessageHeader {
            channel_id: self.ids[item.channel as usize],
            sequence: item.sequence,
            log_time: item.log_time,
            publish_time: item.publish_time,
        };
        self.w
            .write_to_known_channel(&header, &item.data)
            .map_err(|e| e.to_string())?;
        self.counts[item.channel as usize] += 1;
        self.t_first = self.t_first.min(item.log_time);
        self.t_last = self.t_last.max(item.log_time);
        self.dirty = true;
        Ok(())
    }

    /// Finish the current chunk and hand it to the OS (what survives a SIGKILL).
    fn flush(&mut self) -> Result<(), String> {
        if self.dirty {
            self.w.flush().map_err(|e| e.to_string())?;
            self.chunks += 1;
            self.dirty = false;
        }
        Ok(())
    }

    fn bytes(&self) -> u64 {
        std::fs::metadata(&self.path).map(|m| m.len()).unwrap_or(0)
    }

    /// Summary, indexes and the `rosbag2` record; sync. Returns the first error.
    fn finish(mut self, channels: &[ChannelSpec], healthy: bool) -> (FileDone, Option<String>) {
        let mut error = None;
        if self.dirty {
            self.chunks += 1;
        }
        if healthy {
            let file_name = self
                .path
                .file_name()
                .map(|f| f.to_string_lossy().into_owned())
                .unwrap_or_default();
            let t0 = if self.t_first == u64::MAX {
                0
            } else {
                self.t_first
            };
            let mut kv = BTreeMap::new();
            let me = BagFile {
                name: file_name,
                t0,
                t1: self.t_last,
                counts: self.counts.clone(),
            };
            kv.insert(
                "serialized_metadata".to_string(),
                bag_metadata_yaml(channels, std::slice::from_ref(&me)),
            );
            kv.insert("ROS_DISTRO".to_string(), "jazzy".to_string());
            let finished = self
                .w
                .write_metadata(&Metadata {
                    name: "rosbag2".into(),
                    metadata: kv,
                })
                .and_then(|_| self.w.finish().map(|_| ()));
            if let Err(e) = finished {
                error = Some(e.to_string());
            }
        }
        match self.w.into_inner().into_inner() {
            Ok(f) => {
                if let Err(e) = f.sync_all() {
                    error.get_or_insert(e.to_string());
                }
            }
            Err(e) => {
                error.get_or_insert(e.error().to_string());
            }
        }
        let bytes = std::fs::metadata(&self.path).map(|m| m.len()).unwrap_or(0);
        let done = FileDone {
            path: self.path,
            counts: self.counts,
            chunks: self.chunks,
            bytes,
            t0: self.t_first,
            t1: self.t_last,
        };
        (done, error)
    }
}

/// A closed file.
struct FileDone {
    path: PathBuf,
    counts: Vec<u64>,
    chunks: u64,
    bytes: u64,
    /// Log times of its first and last message (`u64::MAX`, 0 when empty).
    t0: u64,
    t1: u64,
}

/// One file of a bag, as `metadata.yaml` lists it.
#[derive(Clone, Debug)]
struct BagFile {
    /// Relative to the bag directory.
    name: String,
    t0: u64,
    t1: u64,
    /// Messages per channel.
    counts: Vec<u64>,
}

fn write_loop(
    first: FileWriter,
    rx: Receiver<Item>,
    pools: [SyncSender<Vec<u8>>; 2],
    dropped: Arc<AtomicU64>,
    opts: RecorderOptions,
    path: PathBuf,
) -> RecordStats {
    crate::record::set_background_priority();
    let channels = &opts.channels;
    let mut file = Some(first);
    let mut index = 0usize;
    let mut totals = vec![0u64; channels.len()];
    let mut files: Vec<String> = Vec::new();
    let mut listed: Vec<BagFile> = Vec::new();
    let mut chunks = 0u64;
    let mut bytes = 0u64;
    let mut error: Option<String> = None;
    let mut next_flush = Instant::now() + opts.flush_period;
    let mut close = |f: FileWriter, error: &mut Option<String>| {
        let (f, e) = f.finish(channels, error.is_none());
        if let Some(e) = e {
            error.get_or_insert(e);
        }
        for (t, n) in totals.iter_mut().zip(&f.counts) {
            *t += n;
        }
        chunks += f.chunks;
        bytes += f.bytes;
        listed.push(BagFile {
            name: f
                .path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
            t0: if f.t0 == u64::MAX { 0 } else { f.t0 },
            t1: f.t1,
            counts: f.counts.clone(),
        });
        files.push(f.path.display().to_string());
    };
    // the writer polls the queue instead of blocking on it: a sender then never has to wake a
    // sleeping receiver (a futex call per message from the control loop)
    // the next file (a split at a chunk boundary)
    let mut rotate =
        |file: &mut Option<FileWriter>, index: &mut usize, error: &mut Option<String>| {
            close(file.take().expect("open file"), error);
            *index += 1;
            match FileWriter::open(&split_path(&path, Some(*index)), channels, &opts.metadata) {
                Ok(f) => *file = Some(f),
                Err(e) => *error = Some(e.to_string()),
            }
        };
    let mut open = true;
    while open {
        loop {
            match rx.try_recv() {
                Ok(item) => {
                    // a duration split follows the messages' log times (as rosbag2's
                    // max_bag_duration), not when this thread got to run
                    let late = file.as_ref().is_some_and(|f| {
                        opts.split.max_duration_s.is_some_and(|d| {
                            f.t_first != u64::MAX
                                && item.log_time.saturating_sub(f.t_first) as f64 * 1e-9 >= d
                        })
                    });
                    if late && error.is_none() {
                        rotate(&mut file, &mut index, &mut error);
                    }
                    match file.as_mut() {
                        Some(f) if error.is_none() => {
                            if let Err(e) = f.write(&item) {
                                error = Some(e);
                            }
                        }
                        _ => {}
                    }
                    if error.is_some() {
                        dropped.fetch_add(1, Ordering::Relaxed);
                    }
                    let _ = pools[item.large as usize].try_send(item.data);
                }
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => {
                    // the recording is over (the loop has stopped): finish at normal priority
                    crate::record::set_normal_priority();
                    open = false;
                    break;
                }
            }
        }
        if Instant::now() >= next_flush {
            next_flush = Instant::now() + opts.flush_period;
            if let Some(f) = file.as_mut().filter(|_| error.is_none()) {
                if let Err(e) = f.flush() {
                    error = Some(e);
                }
            }
            // a size split at the chunk just flushed
            let full = file
                .as_ref()
                .is_some_and(|f| opts.split.max_bytes.is_some_and(|b| f.bytes() >= b));
            if full && open && error.is_none() {
                rotate(&mut file, &mut index, &mut error);
            }
        }
        if open {
            std::thread::sleep(POLL);
        }
    }
    if let Some(f) = file.take() {
        close(f, &mut error);
    }
    if is_bag_dir(&path) {
        // the directory's metadata.yaml, last, as rosbag2 writes it when the recording ends
        let yaml = bag_metadata_yaml(channels, &listed);
        if let Err(e) = std::fs::write(path.join("metadata.yaml"), yaml) {
            error.get_or_insert(format!("metadata.yaml: {e}"));
        }
    }
    RecordStats {
        path: if is_bag_dir(&path) {
            path.display().to_string()
        } else {
            files
                .first()
                .cloned()
                .unwrap_or_else(|| path.display().to_string())
        },
        messages: channels
            .iter()
            .zip(&totals)
            .map(|(c, n)| (c.topic.clone(), *n))
            .collect(),
        dropped: dropped.load(Ordering::Relaxed),
        chunks,
        bytes,
        error,
        files,
    }
}

/// rosbag2's `metadata.yaml` content (version 9) of a bag made of `files`: the directory's
/// `metadata.yaml`, and (with the one file) what `ros2 bag record` also stores in each MCAP
/// file as the `rosbag2` metadata record.
fn bag_metadata_yaml(channels: &[ChannelSpec], files: &[BagFile]) -> String {
    let mut counts = vec![0u64; channels.len()];
    for f in files {
        for (c, n) in counts.iter_mut().zip(&f.counts) {
            *c += n;
        }
    }
    let nonempty = || files.iter().filter(|f| f.counts.iter().sum::<u64>() > 0);
    let t0 = nonempty().map(|f| f.t0).min().unwrap_or(0);
    let t1 = nonempty().map(|f| f.t1).max().unwrap_or(t0);
    let total: u64 = counts.iter().sum();
    let duration = t1.saturating_sub(t0);
    let mut s = String::new();
    s.push_str("rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n");
    s.push_str(&format!(
        "  duration:\n    nanoseconds: {duration}\n  starting_time:\n    nanoseconds_since_epoch: {t0}\n  message_count: {total}\n  topics_with_message_count:\n"
    ));
    for (c, n) in channels.iter().zip(&counts) {
        let qos: String = c
            .qos
            .yaml()
            .lines()
            .map(|l| format!("          {l}\n"))
            .collect();
        s.push_str(&format!(
            "    - topic_metadata:\n        name: {}\n        type: {}\n        serialization_format: cdr\n        offered_qos_profiles:\n{qos}        type_description_hash: \"\"\n      message_count: {n}\n",
            c.topic,
            c.msg.name()
        ));
    }
    s.push_str("  compression_format: \"\"\n  compression_mode: \"\"\n  relative_file_paths:\n");
    for f in files {
        s.push_str(&format!("    - {}\n", f.name));
    }
    s.push_str("  files:\n");
    for f in files {
        let n: u64 = f.counts.iter().sum();
        s.push_str(&format!(
            "    - path: {}\n      starting_time:\n        nanoseconds_since_epoch: {}\n      duration:\n        nanoseconds: {}\n      message_count: {n}\n",
            f.name,
            f.t0,
            f.t1.saturating_sub(f.t0)
        ));
    }
    s.push_str("  custom_data: ~\n  ros_distro: jazzy\n");
    s
}
