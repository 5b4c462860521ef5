//! What one `publish` of each of knr's per-tick messages costs the publishing thread: the part
//! of a tick's compute time that is ros2-client's and RustDDS's (issue 14, part 1).
//!
//! Each message goes to a matched subscriber in a second participant (as a plant, a recorder or
//! `ros2 topic echo` would be), with the QoS of `knr::ros::qos` on both ends, and is timed
//! against its CDR serialization alone (`cdr_encoding::to_vec`, what RustDDS does inside
//! `write`), in the same run: `publish` minus `serialize` is the write path (the history, the
//! hand-over to the event-loop thread and its wake-up). The sending itself happens on RustDDS's
//! event-loop thread and is not in these figures (it is in `bench_latency.sh`'s).
//!
//! The messages are timed in bursts of [`BURST`] (a tick publishes command and status back to
//! back), with an untimed pause after each for the event loop to send them, as it would
//! between ticks; publishing without pauses would time RustDDS's back-pressure instead. The
//! `after_10ms_idle` group times single calls 10 ms apart, as a 100 Hz tick makes them: the
//! same code with cold caches and a core woken from idle.
//!
//! DDS traffic: run inside the namespace, which the bench checks:
//! `./launch_scripts/isolated.sh cargo bench --bench publish`. Figures go to BENCHMARKS.md.

mod common;

use criterion::{criterion_group, criterion_main, Criterion};
use knr::ros::msgs::{
    types, ControllerStatus, DiagnosticArray, DiagnosticStatus, Float64MultiArray, KeyValue, Shared,
};
use knr::ros::{qos, topic_name};
use ros2_client::{Context, Message, MessageTypeName, Node, NodeName, NodeOptions, QosProfile};
use std::hint::black_box;
use std::time::{Duration, Instant};

/// Messages published back to back inside one timing.
const BURST: u64 = 32;
/// The untimed pause after a burst.
const PAUSE: Duration = Duration::from_millis(2);
/// The pause between calls of [`after_idle`]: a 100 Hz tick's period.
const IDLE: Duration = Duration::from_millis(10);
/// How long to wait for the subscriber to match and take a first sample.
const MATCH_TIMEOUT: Duration = Duration::from_secs(15);
const NAMESPACE: &str = "/knr_bench";

fn node(ctx: &Context, name: &str) -> Node {
    ctx.new_node(
        NodeName::new(NAMESPACE, name).expect("node name"),
        NodeOptions::new().start_parameter_services(false),
    )
    .expect("node")
}

/// One topic: the publisher, and a subscriber in the other participant that has taken a first
/// sample (so the writer is matched and acknowledged before any timing).
struct Pair<M: Message> {
    publisher: ros2_client::Publisher<M>,
    _subscription: ros2_client::Subscription<M>,
}

fn pair<M: Message + Clone + std::fmt::Debug + 'static>(
    nodes: (&mut Node, &mut Node),
    rel: &str,
    ty: MessageTypeName,
    (pub_qos, sub_qos): (QosProfile, QosProfile),
    sample: &M,
) -> Pair<M> {
    let name = topic_name(NAMESPACE, rel).expect("topic name");
    let t = nodes.0.create_topic(&name, ty.clone(), &pub_qos).unwrap();
    let publisher = nodes.0.create_publisher(&t, Some(pub_qos)).unwrap();
    let t = nodes.1.create_topic(&name, ty, &sub_qos).unwrap();
    let subscription = nodes.1.create_subscription::<M>(&t, Some(sub_qos)).unwrap();
    let start = Instant::now();
    loop {
        publisher.publish(sample.clone()).expect("publish");
        std::thread::sleep(Duration::from_millis(20));
        if matches!(subscription.take(), Ok(Some(_))) {
            break;
        }
        assert!(
            start.elapsed() < MATCH_TIMEOUT,
            "{rel}: the subscriber took nothing in {MATCH_TIMEOUT:?}"
        );
    }
    Pair {
        publisher,
        _subscription: subscription,
    }
}

/// Time `f` in bursts of `burst` calls with `pause` after each.
fn bursts(c: &mut Criterion, name: &str, mut f: impl FnMut()) {
    c.bench_function(name, |b| {
        b.iter_custom(|iters| timed(iters, BURST, PAUSE, &mut f))
    });
}

/// The total time of `iters` calls of `f`, in bursts of `burst` with an untimed `pause` after
/// each.
fn timed(iters: u64, burst: u64, pause: Duration, f: &mut impl FnMut()) -> Duration {
    let mut total = Duration::ZERO;
    let mut done = 0;
    while done < iters {
        let n = burst.min(iters - done);
        let t = Instant::now();
        for _ in 0..n {
            f();
        }
        total += t.elapsed();
        done += n;
        std::thread::sleep(pause);
    }
    total
}

/// Time `f` called once every [`IDLE`], as a 100 Hz tick calls it: what caches and a sleeping
/// core cost, against the bursts. Few samples (each call waits [`IDLE`] of wall time).
fn after_idle(c: &mut Criterion, name: &str, mut f: impl FnMut()) {
    let mut g = c.benchmark_group("after_10ms_idle");
    g.sample_size(10)
        .sampling_mode(criterion::SamplingMode::Flat)
        .warm_up_time(Duration::from_millis(1))
        .measurement_time(Duration::from_millis(2));
    g.bench_function(name, |b| {
        b.iter_custom(|iters| timed(iters, 1, IDLE, &mut f))
    });
    g.finish();
}

/// The messages as the nodes fill them (Van der Pol: two states, one input).
struct Samples {
    command: Shared<Float64MultiArray>,
    status: Shared<ControllerStatus>,
    diagnostics: DiagnosticArray,
    state: Float64MultiArray,
}

fn samples() -> Samples {
    // the controller's once-a-second status: one entry, 29 key/values
    let values = (0..29)
        .map(|i| KeyValue {
            key: format!("tick_compute_p{i:02}_us"),
            value: format!("{:.1}", 10.0 + i as f64),
        })
        .collect();
    let diagnostics = DiagnosticArray {
        header: Default::default(),
        status: vec![DiagnosticStatus {
            level: DiagnosticStatus::OK,
            name: "knr_controller: loop".into(),
            message: "tracking".into(),
            hardware_id: "knr".into(),
            values,
        }],
    };
    Samples {
        command: Shared(std::sync::Arc::new(common::command())),
        status: Shared(std::sync::Arc::new(common::status())),
        diagnostics,
        state: common::array(vec![0.1, 0.2]),
    }
}

fn serialize<M: serde::Serialize>(m: &M) -> Vec<u8> {
    cdr_encoding::to_vec::<_, byteorder::LittleEndian>(m).expect("serialize")
}

fn publish(c: &mut Criterion) {
    let others = knr::ros::non_loopback_interfaces().expect("read /proc/net/dev");
    assert!(
        others.is_empty(),
        "run inside launch_scripts/isolated.sh (loopback only); other interfaces here: {others:?}"
    );
    let (pub_ctx, sub_ctx) = (
        knr::ros::context(None).unwrap(),
        knr::ros::context(None).unwrap(),
    );
    let (mut pn, mut sn) = (node(&pub_ctx, "publisher"), node(&sub_ctx, "subscriber"));
    let none = Default::default();
    let s = samples();
    let command = pair(
        (&mut pn, &mut sn),
        "command",
        types::float64_multi_array(),
        (
            qos::command_publisher(&none),
            qos::command_subscription(&none),
        ),
        &s.command,
    );
    let status_qos = qos::status_publisher(&none);
    let status = pair(
        (&mut pn, &mut sn),
        "status",
        types::controller_status(),
        (status_qos.clone(), status_qos),
        &s.status,
    );
    let diag_qos = qos::diagnostics_publisher(&none);
    let diagnostics = pair(
        (&mut pn, &mut sn),
        "/diagnostics",
        types::diagnostic_array(),
        (diag_qos.clone(), diag_qos),
        &s.diagnostics,
    );
    let state = pair(
        (&mut pn, &mut sn),
        "state",
        types::float64_multi_array(),
        (qos::state_publisher(&none), qos::state_subscription(&none)),
        &s.state,
    );
    // the command and status as the controller publishes them (a `Shared`: an `Arc` clone),
    // the state as the plant does (a clone), the diagnostics as built each second (moved in:
    // the clone here is the controller's building of it)
    bursts(c, "publish/command", || {
        command.publisher.publish(s.command.clone()).unwrap()
    });
    bursts(c, "serialize/command", || {
        black_box(serialize(black_box(&s.command)));
    });
    bursts(c, "publish/status", || {
        status.publisher.publish(s.status.clone()).unwrap()
    });
    bursts(c, "serialize/status", || {
        black_box(serialize(black_box(&s.status)));
    });
    bursts(c, "publish/diagnostics", || {
        diagnostics
            .publisher
            .publish(s.diagnostics.clone())
            .unwrap()
    });
    bursts(c, "serialize/diagnostics", || {
        black_box(serialize(black_box(&s.diagnostics)));
    });
    bursts(c, "clone/diagnostics", || {
        black_box(black_box(&s.diagnostics).clone());
    });
    after_idle(c, "publish/command", || {
        command.publisher.publish(s.command.clone()).unwrap()
    });
    after_idle(c, "serialize/command", || {
        black_box(serialize(black_box(&s.command)));
    });
    after_idle(c, "publish/status", || {
        status.publisher.publish(s.status.clone()).unwrap()
    });
    bursts(c, "publish/state", || {
        state.publisher.publish(s.state.clone()).unwrap()
    });
    bursts(c, "serialize/state", || {
        black_box(serialize(black_box(&s.state)));
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(1));
    targets = publish
}
criterion_main!(benches);
