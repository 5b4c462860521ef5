//! What recording adds to a control tick: `Recorder::record` of a command and of a status
//! message (serialize into a pooled buffer, `try_send` to the writer thread), against the clone
//! of the command that `publish` already makes, in the same run.
//!
//! Run: `cargo bench --bench record`. Figures go to BENCHMARKS.md as measured.

use criterion::{criterion_group, criterion_main, Criterion};
use knr::record::{ChannelId, ChannelSpec, MsgType, QosDesc, Recorder, RecorderOptions};
use knr::ros::msgs::{ControllerStatus, Float64MultiArray};
use std::hint::black_box;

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
    // large enough that the writer keeps up at criterion's rate
    opts.queue = 1 << 16;
    let mut r = Recorder::create(opts).unwrap();
    let cmd = Float64MultiArray {
        layout: Default::default(),
        data: vec![0.5],
    };
    let status = ControllerStatus {
        state: vec![0.1, 0.2],
        output: vec![0.1],
        setpoint: vec![0.2],
        reference: vec![0.2],
        prediction: vec![0.15],
        command: vec![0.5],
        message: "tracking".into(),
        ..Default::default()
    };
    let mut k = 0u64;
    c.bench_function("record/baseline_clone_command", |b| {
        b.iter(|| black_box(black_box(&cmd).clone()))
    });
    c.bench_function("record/command", |b| {
        b.iter(|| {
            k += 1;
            black_box(r.record(ChannelId(0), k, k, black_box(&cmd)))
        })
    });
    c.bench_function("record/status", |b| {
        b.iter(|| {
            k += 1;
            black_box(r.record(ChannelId(1), k, k, black_box(&status)))
        })
    });
    let st = r.finish();
    eprintln!(
        "recorded {} messages, dropped {}",
        st.messages.values().sum::<u64>(),
        st.dropped
    );
}

criterion_group!(benches, record);
criterion_main!(benches);
