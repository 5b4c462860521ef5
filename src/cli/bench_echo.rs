//! `knr bench-echo`: the baseline of the state -> command latency benchmark. ros2-client
//! alone, on the controller's topics and QoS (`state` in, `command` out, built by the same
//! `ros::qos` functions): each state is answered at once with a zero command, with no
//! controller, ticker, status or recording between them. A plant peer that timestamps each
//! state and the command answering it (`plant_cyclonedds.py --latency`) measures this and
//! `knr controller` with `trigger: state` in the same run (`launch_scripts/bench_latency.sh`),
//! so the controller's own share of the latency is the difference.

use super::node::{runtime, shutdown_signal};
use anyhow::{bail, Context, Result};
use clap::Args;
use futures::StreamExt;
use knr::config::QosOverride;
use knr::ros::msgs::{types, Float64MultiArray};
use knr::ros::qos;

#[derive(Args)]
pub struct BenchEchoArgs {
    /// Namespace of the topics.
    #[arg(long, default_value = "/knr")]
    namespace: String,
    /// Values in each command.
    #[arg(long, default_value_t = 1)]
    inputs: usize,
    /// Stop after this many seconds (default: at a signal).
    #[arg(long)]
    duration: Option<f64>,
}

pub fn run(a: BenchEchoArgs) -> Result<()> {
    if a.inputs == 0 {
        bail!("--inputs must be at least 1");
    }
    let duration = super::args::duration(a.duration)?;
    let rt = runtime()?;
    let ctx = knr::ros::context(None)?;
    let name = ros2_client::NodeName::new(&a.namespace, "bench_echo")
        .map_err(|e| anyhow::anyhow!("--namespace {}: {e:?}", a.namespace))?;
    let mut node = ctx
        .new_node(name, ros2_client::NodeOptions::new().enable_rosout(false))
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let none = QosOverride::default();
    let (sq, cq) = (
        qos::state_subscription(&none),
        qos::command_publisher(&none),
    );
    let topic = |rel: &str, q| {
        let n = knr::ros::topic_name(&a.namespace, rel).context("topic name")?;
        node.create_topic(&n, types::float64_multi_array(), q)
            .map_err(|e| anyhow::anyhow!("{e:?}"))
    };
    let (st, ct) = (topic("state", &sq)?, topic("command", &cq)?);
    let states = node
        .create_subscription::<Float64MultiArray>(&st, Some(sq))
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let commands = node
        .create_publisher::<Float64MultiArray>(&ct, Some(cq))
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    eprintln!(
        "bench-echo: answering {}/state on {}/command",
        a.namespace, a.namespace
    );
    let answered = rt.block_on(async {
        let stream = states.async_stream();
        let end = tokio::time::sleep(duration.unwrap_or(std::time::Duration::MAX / 4));
        let stop = shutdown_signal();
        futures::pin_mut!(stream, end, stop);
        let mut answered = 0u64;
        loop {
            tokio::select! {
                _ = &mut stop => break,
                _ = &mut end => break,
                Some(r) = stream.next() => if r.is_ok() {
                    let u = Float64MultiArray { data: vec![0.0; a.inputs], ..Default::default() };
                    if commands.publish(u).is_ok() {
                        answered += 1;
                    }
                },
            }
        }
        answered
    });
    println!("{}", serde_json::json!({ "answered": answered }));
    Ok(())
}
