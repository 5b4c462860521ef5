//! Reading a bag: every channel and message of an MCAP file, from a complete file or from the
//! complete chunks of a truncated one.
//!
//! A file is read whole into memory (knr runs are tens of MB). When it has no valid summary
//! (the writer was killed), the records are scanned from the start and reading stops at the
//! first incomplete record: every chunk the writer had flushed is recovered, and
//! [`Bag::recovered`] says why the rest is missing.

use super::RecordError;
use mcap::read::{ChannelAccumulator, LinearReader, Options};
use mcap::records::Record;
use serde::de::DeserializeOwned;
use std::collections::BTreeMap;
use std::path::Path;

/// A channel of a bag.
#[derive(Clone, Debug)]
pub struct BagChannel {
    /// MCAP channel id.
    pub id: u16,
    /// Topic name.
    pub topic: String,
    /// Schema name (the ROS type, `pkg/msg/Type`), empty without a schema.
    pub schema_name: String,
    /// Schema encoding (`ros2msg`).
    pub schema_encoding: String,
    /// Message encoding (`cdr`).
    pub message_encoding: String,
    /// Channel metadata (`offered_qos_profiles`).
    pub metadata: BTreeMap<String, String>,
}

impl BagChannel {
    fn of(ch: &mcap::Channel) -> Self {
        let schema = ch.schema.as_ref();
        BagChannel {
            id: ch.id,
            topic: ch.topic.clone(),
            schema_name: schema.map(|s| s.name.clone()).unwrap_or_default(),
            schema_encoding: schema.map(|s| s.encoding.clone()).unwrap_or_default(),
            message_encoding: ch.message_encoding.clone(),
            metadata: ch.metadata.clone(),
        }
    }
}

/// A message of a bag.
#[derive(Clone, Debug)]
pub struct BagMessage {
    /// Index into [`Bag::channels`].
    pub channel: usize,
    /// Sequence number within its channel.
    pub sequence: u32,
    /// Log time (ns since the epoch): when it was received or sent.
    pub log_time: u64,
    /// Publish time (ns): the sender's time where known.
    pub publish_time: u64,
    /// Serialized bytes (CDR with its encapsulation header).
    pub data: Vec<u8>,
}

/// An MCAP file in memory.
#[derive(Clone, Debug)]
pub struct Bag {
    /// The file.
    pub path: String,
    /// MCAP profile (`ros2`).
    pub profile: String,
    /// Channels, in the order they appear.
    pub channels: Vec<BagChannel>,
    /// Messages, in file order.
    pub messages: Vec<BagMessage>,
    /// Metadata records (name -> key/values).
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// `Some(reason)` when the file was incomplete and only its complete chunks were read.
    pub recovered: Option<String>,
}

/// The MCAP files of a rosbag2 directory, in order: its `metadata.yaml`'s
/// `relative_file_paths`, or without one (a recording cut short) its `.mcap` files by name.
pub fn bag_files(dir: &Path) -> Result<Vec<std::path::PathBuf>, RecordError> {
    let name = dir.display().to_string();
    let io = |e: std::io::Error| RecordError::Io(name.clone(), e.to_string());
    let meta = dir.join("metadata.yaml");
    if meta.is_file() {
        let text = std::fs::read_to_string(&meta).map_err(io)?;
        let v: serde_yaml_ng::Value = serde_yaml_ng::from_str(&text)
            .map_err(|e| RecordError::Content(meta.display().to_string(), e.to_string()))?;
        let files = v["rosbag2_bagfile_information"]["relative_file_paths"]
            .as_sequence()
            .ok_or_else(|| {
                RecordError::Content(
                    meta.display().to_string(),
                    "no rosbag2_bagfile_information.relative_file_paths".into(),
                )
            })?;
        return Ok(files
            .iter()
            .filter_map(|f| f.as_str())
            .map(|f| dir.join(f))
            .collect());
    }
    let mut files: Vec<std::path::PathBuf> = std::fs::read_dir(dir)
        .map_err(io)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    // run_2.mcap before run_10.mcap
    files.sort_by_key(|p| {
        let stem = p
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let index = stem.rsplit('_').next().and_then(|i| i.parse::<u64>().ok());
        (index, stem)
    });
    if files.is_empty() {
        return Err(RecordError::Content(
            name,
            "a directory without .mcap files".into(),
        ));
    }
    Ok(files)
}

/// Largest uncompressed chunk accepted (bytes), and largest ratio to its compressed size
/// (with a floor of 1 MiB). Why knr checks what the mcap crate does not: mcap 0.26 allocates
/// the uncompressed size a chunk header claims before it decompresses, so a 26 KB file whose
/// chunk claims 4e18 bytes aborted `knr identify` (found by `launch_scripts/fuzz.sh`, kept in
/// `fuzz/regressions/mcap/`). Real chunks are a few MiB (rosbag2 and knr write about 1-4 MiB)
/// and zstd/lz4 reach ratios of tens on CDR.
const MAX_CHUNK_BYTES: u64 = 1 << 30;
const MAX_CHUNK_RATIO: u64 = 1000;

fn chunk_size_plausible(h: &mcap::records::ChunkHeader) -> bool {
    let by_ratio = h
        .compressed_size
        .saturating_mul(MAX_CHUNK_RATIO)
        .max(1 << 20);
    h.uncompressed_size <= MAX_CHUNK_BYTES.min(by_ratio)
}

/// The data section's messages, in file order, into `bag` (channels as they are first used);
/// the map is channel id -> index into `bag.channels`. The first error ends the read and is
/// kept in `stop` (a killed recording ends mid-chunk). Why not `mcap::MessageStream`: in
/// mcap 0.26 it sets no record length limit, so a record inside a chunk claiming 1e18 bytes
/// made it reserve that much and abort the process (72 files from `launch_scripts/fuzz.sh`,
/// `fuzz/regressions/mcap/`). The linear reader built by `sans_magic` bounds every record,
/// chunk and decompressed record by the file's size, and `ChannelAccumulator` keeps
/// `MessageStream`'s checks (schema id 0, conflicting redefinitions, unknown channel).
fn read_messages(buf: &[u8], bag: &mut Bag, stop: &mut Option<String>) -> BTreeMap<u16, usize> {
    let mut ids: BTreeMap<u16, usize> = BTreeMap::new();
    let mut links = ChannelAccumulator::default();
    for rec in LinearReader::sans_magic(&buf[8..]) {
        let linked = match rec {
            Ok(Record::Schema { header, data }) => links.add_schema(header, data),
            Ok(Record::Channel(ch)) => links.add_channel(ch),
            Ok(Record::Message { header, data }) => match links.get(header.channel_id) {
                Some(ch) => {
                    let idx = *ids.entry(ch.id).or_insert_with(|| {
                        bag.channels.push(BagChannel::of(&ch));
                        bag.channels.len() - 1
                    });
                    bag.messages.push(BagMessage {
                        channel: idx,
                        sequence: header.sequence,
                        log_time: header.log_time,
                        publish_time: header.publish_time,
                        data: data.into_owned(),
                    });
                    Ok(())
                }
                None => Err(mcap::McapError::UnknownChannel(
                    header.sequence,
                    header.channel_id,
                )),
            },
            Ok(Record::DataEnd(_)) | Ok(Record::Footer(_)) => break,
            Ok(_) => Ok(()),
            Err(e) => Err(e),
        };
        if let Err(e) = linked {
            stop.get_or_insert(e.to_string());
            break;
        }
    }
    ids
}

impl Bag {
    /// Read a bag: an MCAP file, or a rosbag2 directory (all its files, as one bag).
    pub fn open(path: &Path) -> Result<Bag, RecordError> {
        if path.is_dir() {
            let mut bag = Self::open_many(&bag_files(path)?)?;
            bag.path = path.display().to_string();
            return Ok(bag);
        }
        let name = path.display().to_string();
        let buf = std::fs::read(path).map_err(|e| RecordError::Io(name.clone(), e.to_string()))?;
        Self::from_bytes(&name, &buf)
    }

    /// Read a bag from its bytes (`name` for messages). A panic inside the mcap crate on a
    /// malformed file (fuzzing found slice indexing past a record) comes back as an error.
    pub fn from_bytes(name: &str, buf: &[u8]) -> Result<Bag, RecordError> {
        std::panic::catch_unwind(|| Self::parse(name, buf)).unwrap_or_else(|_| {
            Err(RecordError::Content(
                name.to_string(),
                "the MCAP reader failed on a malformed record".into(),
            ))
        })
    }

    fn parse(name: &str, buf: &[u8]) -> Result<Bag, RecordError> {
        let mc = |e: mcap::McapError| RecordError::Mcap(name.to_string(), e.to_string());
        if buf.len() < 8 || &buf[..8] != b"\x89MCAP0\r\n" {
            return Err(RecordError::Content(
                name.to_string(),
                "not an MCAP file (bad magic)".into(),
            ));
        }
        let complete = mcap::read::Summary::read(buf).ok().flatten().is_some();
        let opts = if complete {
            enumset::EnumSet::empty()
        } else {
            enumset::EnumSet::only(Options::IgnoreEndMagic)
        };
        let mut bag = Bag {
            path: name.to_string(),
            profile: String::new(),
            channels: Vec::new(),
            messages: Vec::new(),
            metadata: BTreeMap::new(),
            recovered: None,
        };
        // header and metadata records (outside chunks)
        let mut stop: Option<String> = None;
        for rec in LinearReader::new_with_options(buf, opts).map_err(mc)? {
            match rec {
                Ok(Record::Chunk { header, .. }) if !chunk_size_plausible(&header) => {
                    return Err(RecordError::Content(
                        name.to_string(),
                        format!(
                            "a chunk claims {} bytes uncompressed from {} ({}): refused",
                            header.uncompressed_size, header.compressed_size, header.compression
                        ),
                    ));
                }
                Ok(Record::Header(h)) => bag.profile = h.profile,
                Ok(Record::Metadata(m)) => {
                    bag.metadata.insert(m.name, m.metadata);
                }
                Ok(_) => {}
                Err(e) => {
                    stop = Some(e.to_string());
                    break;
                }
            }
        }
        let ids = read_messages(buf, &mut bag, &mut stop);
        if !complete {
            bag.recovered = Some(stop.unwrap_or_else(|| "no summary section".into()));
        }
        if bag.recovered.is_none() {
            // channels without messages are listed in the summary
            if let Ok(Some(s)) = mcap::read::Summary::read(buf) {
                let mut ids = ids;
                for (id, ch) in &s.channels {
                    if !ids.contains_key(id) {
                        ids.insert(*id, bag.channels.len());
                        bag.channels.push(BagChannel::of(ch));
                    }
                }
            }
        }
        Ok(bag)
    }

    /// Read several files of one recording (a split one: `run_0.mcap`, `run_1.mcap`, ...) as
    /// one bag: channels are matched by topic and type, messages kept in log-time order.
    pub fn open_many(paths: &[impl AsRef<Path>]) -> Result<Bag, RecordError> {
        let mut bags = paths
            .iter()
            .map(|p| Bag::open(p.as_ref()))
            .collect::<Result<Vec<_>, _>>()?;
        // (a directory among them was read whole by `open`)
        if bags.len() == 1 {
            return Ok(bags.pop().expect("one"));
        }
        let mut out = Bag {
            path: bags
                .iter()
                .map(|b| b.path.as_str())
                .collect::<Vec<_>>()
                .join(" + "),
            profile: bags.first().map(|b| b.profile.clone()).unwrap_or_default(),
            channels: Vec::new(),
            messages: Vec::new(),
            metadata: BTreeMap::new(),
            recovered: None,
        };
        let mut why = Vec::new();
        for b in bags {
            let map: Vec<usize> = b
                .channels
                .iter()
                .map(|c| {
                    match out
                        .channels
                        .iter()
                        .position(|o| o.topic == c.topic && o.schema_name == c.schema_name)
                    {
                        Some(i) => i,
                        None => {
                            out.channels.push(c.clone());
                            out.channels.len() - 1
                        }
                    }
                })
                .collect();
            for mut m in b.messages {
                m.channel = map[m.channel];
                out.messages.push(m);
            }
            for (k, v) in b.metadata {
                out.metadata.entry(k).or_insert(v);
            }
            if let Some(r) = b.recovered {
                why.push(format!("{}: {r}", b.path));
            }
        }
        out.messages.sort_by_key(|m| m.log_time);
        if !why.is_empty() {
            out.recovered = Some(why.join("; "));
        }
        Ok(out)
    }

    /// The channel on `topic`.
    pub fn channel(&self, topic: &str) -> Option<usize> {
        self.channels.iter().position(|c| c.topic == topic)
    }

    /// The one channel of type `schema` whose topic is `suffix` or ends with `/suffix`
    /// (`state` finds `/knr/state` and `/robot1/state`). An error when none or several match.
    pub fn find(&self, schema: &str, suffix: &str) -> Result<usize, RecordError> {
        let hits: Vec<usize> = (0..self.channels.len())
            .filter(|&i| {
                let c = &self.channels[i];
                c.schema_name == schema
                    && (c.topic == suffix || c.topic.ends_with(&format!("/{suffix}")))
            })
            .collect();
        match hits.as_slice() {
            [i] => Ok(*i),
            [] => Err(RecordError::Content(
                self.path.clone(),
                format!("no {schema} channel named .../{suffix}"),
            )),
            _ => Err(RecordError::Content(
                self.path.clone(),
                format!(
                    "several {schema} channels end with /{suffix} ({}): name one",
                    hits.iter()
                        .map(|&i| self.channels[i].topic.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            )),
        }
    }

    /// Messages of one channel, in log-time order.
    pub fn on(&self, channel: usize) -> Vec<&BagMessage> {
        let mut v: Vec<&BagMessage> = self
            .messages
            .iter()
            .filter(|m| m.channel == channel)
            .collect();
        v.sort_by_key(|m| m.log_time);
        v
    }

    /// Decode a message as `T` (CDR, either byte order).
    pub fn decode<T: DeserializeOwned>(&self, m: &BagMessage) -> Result<T, RecordError> {
        let err = |why: String| {
            RecordError::Decode(
                self.path.clone(),
                self.channels[m.channel].topic.clone(),
                m.sequence,
                why,
            )
        };
        if m.data.len() < 4 {
            return Err(err("shorter than the CDR header".into()));
        }
        let body = &m.data[4..];
        let r = match m.data[1] {
            0 => cdr_encoding::from_bytes::<T, byteorder::BigEndian>(body),
            1 => cdr_encoding::from_bytes::<T, byteorder::LittleEndian>(body),
            e => return Err(err(format!("unsupported encapsulation 0x{e:02x}"))),
        };
        r.map(|(v, _)| v).map_err(|e| err(e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::super::writer::{ChannelSpec, QosDesc, Recorder, RecorderOptions};
    use super::super::MsgType;
    use super::*;

    /// A chunk whose header claims 4 EiB uncompressed is refused with a reason (mcap 0.26 would
    /// allocate it and abort the process).
    #[test]
    fn a_chunk_claiming_a_huge_uncompressed_size_is_refused() {
        let seed =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/seeds/mcap/controller_0.5s.mcap");
        let mut b = std::fs::read(&seed).unwrap();
        assert!(Bag::from_bytes("seed", &b).is_ok());
        // the first record after the header is the first chunk: op, u64 length, then
        // start time, end time, uncompressed size
        let header_len = u64::from_le_bytes(b[9..17].try_into().unwrap()) as usize;
        let chunk = 8 + 9 + header_len;
        assert_eq!(b[chunk], 0x06, "a chunk");
        let at = chunk + 9 + 16;
        b[at..at + 8].copy_from_slice(&(1u64 << 62).to_le_bytes());
        match Bag::from_bytes("forged", &b) {
            Err(RecordError::Content(_, why)) => assert!(why.contains("uncompressed"), "{why}"),
            Err(e) => panic!("another error: {e}"),
            Ok(_) => panic!("read"),
        }
    }
    use crate::wire::{ControllerStatus, Float64MultiArray};
    use rand::{Rng, SeedableRng};

    fn channels() -> Vec<ChannelSpec> {
        let q = QosDesc {
            reliable: true,
            transient_local: false,
            depth: 1,
        };
        vec![
            ChannelSpec {
                topic: "/knr/state".into(),
                msg: MsgType::Float64MultiArray,
                qos: q,
            },
            ChannelSpec {
                topic: "/knr/status".into(),
                msg: MsgType::ControllerStatus,
                qos: q,
            },
        ]
    }

    fn record(path: &Path, count: u64, finish: bool) -> Option<Vec<u8>> {
        let mut opts = RecorderOptions::new(path, channels());
        // a chunk per flush: flush often so that the file has many chunks
        opts.flush_period = std::time::Duration::from_millis(1);
        let mut r = Recorder::create(opts).unwrap();
        for k in 0..count {
            let x = Float64MultiArray {
                layout: Default::default(),
                data: vec![k as f64, -(k as f64)],
            };
            assert!(r.record(super::super::ChannelId(0), 1000 + k, 999 + k, &x));
            let s = ControllerStatus {
                phase: (k % 3) as u8,
                message: format!("tick {k}"),
                ..Default::default()
            };
            assert!(r.record(super::super::ChannelId(1), 1000 + k, 1000 + k, &s));
            if k % 50 == 49 {
                std::thread::sleep(std::time::Duration::from_millis(3));
            }
        }
        if finish {
            let st = r.finish();
            assert_eq!(st.error, None);
            assert_eq!(st.messages["/knr/state"], count);
            assert_eq!(st.dropped, 0);
            None
        } else {
            // what a SIGKILL leaves: the bytes on disk before the summary is written, once
            // the writer has flushed every message (or after 30 s, when the test fails)
            let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
            loop {
                let bytes = std::fs::read(path).unwrap();
                let n = Bag::from_bytes("k", &bytes).map_or(0, |b| b.messages.len());
                if n as u64 >= 2 * count || std::time::Instant::now() > deadline {
                    std::mem::forget(r);
                    return Some(bytes);
                }
                std::thread::sleep(std::time::Duration::from_millis(5));
            }
        }
    }

    #[test]
    fn a_finished_recording_reads_back_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.mcap");
        record(&p, 500, true);
        let bag = Bag::open(&p).unwrap();
        assert_eq!(bag.profile, "ros2");
        assert!(bag.recovered.is_none());
        assert_eq!(bag.channels.len(), 2);
        let st = bag.find("std_msgs/msg/Float64MultiArray", "state").unwrap();
        let msgs = bag.on(st);
        assert_eq!(msgs.len(), 500);
        for (k, m) in msgs.iter().enumerate() {
            assert_eq!(m.sequence, k as u32 + 1);
            assert_eq!(m.log_time, 1000 + k as u64);
            assert_eq!(m.publish_time, 999 + k as u64);
            let x: Float64MultiArray = bag.decode(m).unwrap();
            assert_eq!(x.data, vec![k as f64, -(k as f64)]);
        }
        let sc = bag.find("knr_msgs/msg/ControllerStatus", "status").unwrap();
        let s: ControllerStatus = bag.decode(bag.on(sc)[7]).unwrap();
        assert_eq!((s.phase, s.message.as_str()), (1, "tick 7"));
        assert!(bag.metadata.contains_key("rosbag2"));
        assert!(bag.metadata["rosbag2"]["serialized_metadata"].contains("message_count: 1000"));
    }

    #[test]
    fn a_split_recording_is_complete_files_that_read_back_as_one() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("s.mcap");
        let mut opts = RecorderOptions::new(&p, channels());
        opts.split.max_duration_s = Some(99.5e-9); // a new file at 100 ns of log time
        let mut r = Recorder::create(opts).unwrap();
        let x = Float64MultiArray {
            layout: Default::default(),
            data: vec![1.0, 2.0],
        };
        for k in 0..600u64 {
            assert!(r.record(super::super::ChannelId(0), k, k, &x));
        }
        let st = r.finish();
        assert_eq!(st.error, None);
        // the files follow the log times, however the writer thread was scheduled
        assert_eq!(st.files.len(), 6, "{:?}", st.files);
        assert!(st.files[0].ends_with("s_0.mcap"), "{:?}", st.files);
        let mut total = 0;
        for f in &st.files {
            let b = Bag::open(Path::new(f)).unwrap();
            assert!(b.recovered.is_none(), "{f} incomplete");
            assert_eq!(b.channels.len(), 2);
            assert_eq!(b.messages.len(), 100, "{f}");
            total += b.messages.len();
        }
        assert_eq!(total, 600);
        let all = Bag::open_many(&st.files).unwrap();
        let seq: Vec<u32> = all.messages.iter().map(|m| m.sequence).collect();
        assert_eq!(seq, (1..=600).collect::<Vec<u32>>());
        assert_eq!(st.messages["/knr/state"], 600);
    }

    #[test]
    fn a_killed_recording_gives_back_every_complete_chunk() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("k.mcap");
        let bytes = record(&p, 400, false).unwrap();
        let full = Bag::from_bytes("k", &bytes).unwrap();
        assert!(full.recovered.is_some());
        // `record` returns once the writer has flushed every one of the 2 x 400 messages, so
        // every one of them is in a complete chunk and must come back, in order (it accepted
        // 2 of 800 before: a reader that lost all but the first chunk passed)
        assert_eq!(
            full.messages.len(),
            800,
            "messages recovered of 800 on disk"
        );
        for ch in 0..2 {
            let seq: Vec<u32> = full.on(ch).iter().map(|m| m.sequence).collect();
            assert_eq!(seq, (1..=400).collect::<Vec<u32>>(), "channel {ch}");
        }
        // cut anywhere (seeded): what is read is a prefix of the stream, decodable, in order
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut last = 0;
        let mut cuts: Vec<usize> = (0..40).map(|_| rng.random_range(8..=bytes.len())).collect();
        cuts.sort();
        for cut in cuts {
            let b = Bag::from_bytes("cut", &bytes[..cut]).unwrap();
            assert!(b.messages.len() >= last, "more bytes, fewer messages");
            last = b.messages.len();
            for (i, m) in b.messages.iter().enumerate() {
                let f = &full.messages[i];
                assert_eq!(
                    (m.channel, m.sequence, &m.data),
                    (f.channel, f.sequence, &f.data)
                );
            }
        }
        assert!(Bag::from_bytes("x", b"not an mcap").is_err());
    }
}
