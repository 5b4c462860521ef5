//! What recording adds to a control tick: `Recorder::record` of a command and of a status
//! message (serialize into a pooled buffer, `try_send` to the writer thread), against the clone
//! of the command that `publish` already makes, in the same run.
//!
//! The recorder drops a message rather than allocate when every pooled buffer is queued, and a
//! drop is cheaper than a record; so the messages are timed in batches of [`BATCH`], with a
//! pause outside the timing after each for the writer to hand the buffers back, and the bench
//! fails if any message was dropped.
//!
//! Run: `cargo bench --bench record`. Figures go to BENCHMARKS.md as measured.

mod common;

use criterion::{criterion_group, criterion_main, Criterion};
use knr::record::{ChannelId, ChannelSpec, MsgType, QosDesc, Recorder, RecorderOptions};
use std::hint::black_box;
use std::time::{Duration, Instant};

/// Messages timed back to back (an eighth of the pool).
const BATCH: u64 = 8192;
/// The untimed pause after a batch (the writer polls every 5 ms).
const PAUSE: Duration = Duration::from_millis(15);

fn record(c: &mut Criterion) {
    let dir = tempfile::tempdir().unwrap();
    let q = QosDesc {
        reliable: true,
        transient_local: false,
        depth: 1,
    };
    let spec = |topic: &str, msg| ChannelSpec {
        topic: topic.into(),
        msg,
        qos: q,
    };
    let mut opts = RecorderOptions::new(
        dir.path().join("bench.mcap"),
        vec![
            spec("/knr/command", MsgType::Float64MultiArray),
            spec("/knr/status", MsgType::ControllerStatus),
        ],
    );
    opts.queue = 1 << 16;
    let mut r = Recorder::create(opts).unwrap();
    let (cmd, status) = (common::command(), common::status());
    let mut k = 0u64;
    c.bench_function("record/baseline_clone_command", |b| {
        b.iter(|| black_box(black_box(&cmd).clone()))
    });
    let mut bench = |name: &str, msg: &dyn Fn(&mut Recorder, u64) -> bool| {
        c.bench_function(name, |b| {
            b.iter_custom(|iters| {
                let mut total = Duration::ZERO;
                let mut done = 0;
                while done < iters {
                    let n = BATCH.min(iters - done);
                    let t = Instant::now();
                    for _ in 0..n {
                        k += 1;
                        black_box(msg(&mut r, k));
                    }
                    total += t.elapsed();
                    done += n;
                    std::thread::sleep(PAUSE);
                }
                total
            })
        });
    };
    bench("record/command", &|r, k| {
        r.record(ChannelId(0), k, k, black_box(&cmd))
    });
    bench("record/status", &|r, k| {
        r.record(ChannelId(1), k, k, black_box(&status))
    });
    let st = r.finish();
    eprintln!(
        "recorded {} messages, dropped {}",
        st.messages.values().sum::<u64>(),
        st.dropped
    );
    assert_eq!(
        st.dropped, 0,
        "dropped messages: the figures would include drops"
    );
}

criterion_group!(benches, record);
criterion_main!(benches);
