//! Faults over DDS: the plant stops (safe command within `state_timeout_s` + one period, then
//! recovery when it returns) and bad state messages (NaN, wrong length, empty). A ros2-client
//! peer in the test process watches the topics. Runs inside the private network namespace.

use crate::common::*;
use knr::ros::msgs::{ControllerStatus, Float64MultiArray, KoopmanModelMsg};
use knr::ros::{msgs, topic_name};
use ros2_client::qos::{Durability, History};
use ros2_client::{Context, NodeName, NodeOptions, QosProfile};
use std::time::{Duration, Instant};

struct Peer {
    _ctx: Context,
    node: ros2_client::Node,
}

impl Peer {
    fn new(domain: u16) -> Peer {
        let ctx =
            Context::with_options(ros2_client::ContextOptions::new().domain_id(domain)).unwrap();
        let node = ctx
            .new_node(
                NodeName::new("/knr", "test_peer").unwrap(),
                NodeOptions::new(),
            )
            .unwrap();
        Peer { _ctx: ctx, node }
    }

    fn sub<M: 'static>(
        &mut self,
        topic: &str,
        ty: ros2_client::MessageTypeName,
        qos: QosProfile,
    ) -> ros2_client::Subscription<M> {
        let t = self
            .node
            .create_topic(&topic_name("/knr", topic).unwrap(), ty, &qos)
            .unwrap();
        self.node.create_subscription(&t, Some(qos)).unwrap()
    }
}

fn best_effort() -> QosProfile {
    QosProfile::subscription_default()
}

/// How often the fault tests poll (their events are timed to the millisecond).
const EVERY: Duration = Duration::from_millis(1);

#[test]
fn stopping_the_plant_gives_the_safe_command_and_restarting_resumes() {
    require_isolation();
    let dir = tempfile::tempdir().unwrap();
    let domain = 70;
    let text = set_key(&config_text("van_der_pol"), "explore_s", "8.0");
    let cfg_path = write(dir.path(), "vdp.yaml", &text);
    let cfg = knr::config::Config::load(&cfg_path).unwrap();
    let timeout = cfg.controller.state_timeout_s;
    let period = cfg.controller.dt();

    let mut peer = Peer::new(domain);
    let states =
        peer.sub::<Float64MultiArray>("state", msgs::types::float64_multi_array(), best_effort());
    let status =
        peer.sub::<ControllerStatus>("status", msgs::types::controller_status(), best_effort());
    let commands = peer.sub::<Float64MultiArray>(
        "command",
        msgs::types::float64_multi_array(),
        best_effort().history(History::KeepLast { depth: 100 }),
    );

    let plant = Node::plant(domain, &cfg_path, 60.0, &dir.path().join("plant1.log"));
    let summary = dir.path().join("summary.json");
    let ctl = Node::controller(
        domain,
        &cfg_path,
        30.0,
        &summary,
        &dir.path().join("ctl.log"),
    );

    // wait for tracking
    let tracking = poll(Duration::from_secs(25), EVERY, || {
        while let Ok(Some((s, _))) = status.take() {
            if s.phase == 1 {
                return Some(());
            }
        }
        None
    });
    assert!(
        tracking.is_some(),
        "never reached track:\n{}",
        tail(&dir.path().join("ctl.log"))
    );
    // a late subscriber gets the latched model
    let model = peer.sub::<KoopmanModelMsg>(
        "model",
        msgs::types::koopman_model(),
        QosProfile::publisher_default().durability(Durability::TransientLocal),
    );
    let m = poll(Duration::from_secs(5), EVERY, || {
        model.take().ok().flatten()
    });
    let (m, _) = m.expect("latched model received by a late subscriber");
    assert!(m.version >= 1);
    assert_eq!(m.a.len(), m.basis.len() * m.basis.len());
    assert_eq!(m.states, vec!["x1".to_string(), "x2".into()]);

    // watch the states for 2 s, then stop the plant hard (SIGKILL: no goodbye)
    let mut last_state = None;
    // the plant's DDS source timestamp of the last state (ns, the host's clock)
    let mut last_state_src = None;
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(2) {
        if let Ok(Some((_, info))) = states.take() {
            last_state = Some(Instant::now());
            last_state_src = info.source_timestamp().map(|t| t.to_nanos());
        }
        std::thread::sleep(Duration::from_micros(200));
    }
    plant.kill();
    let mut last_state = last_state.expect("states were flowing");
    while let Ok(Some(_)) = commands.take() {}
    let safe = poll(Duration::from_secs(3), EVERY, || {
        if let Ok(Some((_, info))) = states.take() {
            last_state = Instant::now();
            last_state_src = info.source_timestamp().map(|t| t.to_nanos());
        }
        while let Ok(Some((s, _))) = status.take() {
            if s.phase == 2 {
                return Some((Instant::now(), s));
            }
        }
        None
    });
    let (t_safe, s) = safe.expect("no safe status after the plant stopped");
    // the delay on the senders' clocks: the safe status's header stamp (the controller's
    // tick) after the last state's source timestamp, so this test's own polling and
    // scheduling do not count
    let stamp = s.header.stamp.sec as i64 * 1_000_000_000 + s.header.stamp.nanosec as i64;
    let delay = (stamp - last_state_src.expect("source timestamps")) as f64 * 1e-9;
    let seen = (t_safe - last_state).as_secs_f64();
    let bound = timeout + period + 0.005;
    eprintln!(
        "safe status {delay:.4} s after the last state (bound: timeout {timeout} + period {period} + 5 ms); seen here {seen:.4} s after; message: {}",
        s.message
    );
    // the states are best effort: the last one this test saw may not have reached the
    // controller (seen once in CI on a loaded VM: safe 0.492 s after it), whose own last state
    // is then a period older, so the lower bound allows one period
    assert!(
        delay > timeout - period,
        "safe after {delay} s, before the {timeout} s timeout less one period {period}"
    );
    assert!(delay <= bound, "{delay} > {bound}");
    assert!(s.message.contains("stale"), "{}", s.message);
    // the safe command (zero) is what goes out now
    std::thread::sleep(Duration::from_millis(100));
    let mut last_cmd = None;
    while let Ok(Some((c, _))) = commands.take() {
        last_cmd = Some(c.data);
    }
    assert_eq!(last_cmd, Some(vec![0.0]), "safe command");

    // the plant comes back: tracking resumes
    let plant2 = Node::plant(domain, &cfg_path, 60.0, &dir.path().join("plant2.log"));
    let resumed = poll(Duration::from_secs(10), EVERY, || {
        while let Ok(Some((s, _))) = status.take() {
            if s.phase == 1 {
                return Some(s);
            }
        }
        None
    });
    let s = resumed.expect("tracking did not resume");
    assert_eq!(s.state_timeouts, 1);
    assert!(ctl.wait(Duration::from_secs(60)));
    plant2.terminate();
    let sum = crate::common::summary(&summary);
    eprintln!(
        "after recovery: summary state_timeouts {}, tracking_mse_settled {}",
        sum["state_timeouts"], sum["tracking_mse_settled"]
    );
    assert_eq!(sum["state_timeouts"], 1);
}

#[test]
fn bad_state_messages_are_counted_and_do_not_stop_the_loop() {
    require_isolation();
    let dir = tempfile::tempdir().unwrap();
    let domain = 71;
    let text = set_key(&config_text("van_der_pol"), "explore_s", "8.0");
    let cfg_path = write(dir.path(), "vdp.yaml", &text);
    let mut peer = Peer::new(domain);
    let status =
        peer.sub::<ControllerStatus>("status", msgs::types::controller_status(), best_effort());
    let qos = QosProfile::publisher_default().history(History::KeepLast { depth: 10 });
    let t = peer
        .node
        .create_topic(
            &topic_name("/knr", "state").unwrap(),
            msgs::types::float64_multi_array(),
            &qos,
        )
        .unwrap();
    let bad_pub = peer
        .node
        .create_publisher::<Float64MultiArray>(&t, Some(qos))
        .unwrap();

    let plant = Node::plant(domain, &cfg_path, 45.0, &dir.path().join("plant.log"));
    let summary = dir.path().join("summary.json");
    // 30 s: discovery, then the 15 s of bad states
    let ctl = Node::controller(
        domain,
        &cfg_path,
        30.0,
        &summary,
        &dir.path().join("ctl.log"),
    );
    let bad: [Vec<f64>; 5] = [
        vec![f64::NAN, 0.0],
        vec![0.0, f64::INFINITY],
        vec![1.0, 2.0, 3.0],
        vec![1.0],
        vec![],
    ];
    let mut sent = 0u64;
    let mut max_rejected = 0;
    let send = |sent: &mut u64| {
        let data = bad[*sent as usize % bad.len()].clone();
        bad_pub
            .publish(Float64MultiArray {
                layout: Default::default(),
                data,
            })
            .unwrap();
        *sent += 1;
        std::thread::sleep(Duration::from_millis(50));
    };
    // until the controller reports the first rejection (discovery done), then 20 Hz for 15 s,
    // through explore and track, counted from there
    let t0 = Instant::now();
    while max_rejected == 0 {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "no rejection reported in 30 s"
        );
        send(&mut sent);
        while let Ok(Some((s, _))) = status.take() {
            max_rejected = max_rejected.max(s.rejected_messages);
        }
    }
    let (sent_before, rejected_before) = (sent, max_rejected);
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(15) {
        send(&mut sent);
    }
    while let Ok(Some((s, _))) = status.take() {
        max_rejected = max_rejected.max(s.rejected_messages);
    }
    assert!(
        ctl.wait(Duration::from_secs(60)),
        "controller failed:\n{}",
        tail(&dir.path().join("ctl.log"))
    );
    plant.terminate();
    let s = crate::common::summary(&summary);
    let rejected = s["rejected_messages"].as_u64().unwrap();
    let settled = f(&s, "tracking_mse_settled");
    let (sent_after, rejected_after) = (sent - sent_before, rejected - rejected_before);
    eprintln!("bad states: sent {sent} ({sent_after} after the first rejection), summary rejected_messages {rejected} ({rejected_after} after), status saw {max_rejected}, settled MSE {settled:.3e}");
    // the state reader is best effort with depth 1: a bad sample can be overwritten by a good
    // one before the loop takes it, so allow a small loss, never an excess
    assert!(rejected <= sent, "{rejected} of {sent}");
    assert!(
        rejected_after as f64 >= 0.9 * sent_after as f64,
        "{rejected_after} of {sent_after} after the first rejection"
    );
    assert!(max_rejected > 0, "status reports rejected messages");
    // measured 4.3e-8 (over the few seconds of tracking here); 23x, not 10x: the loop runs in
    // real time on a loaded 2-core VM while this test floods it
    assert!(settled <= 1e-6, "tracking suffered: {settled:e}");
    assert_eq!(s["state_timeouts"], 0);
}

/// A controller killed with SIGKILL sends no last safe command: the plant node applies its own
/// safe input once no command came for `plant.command_timeout_s` (as a robot driver's command
/// timeout), and the unicycle, moving while tracked, stands still.
#[test]
fn a_killed_controller_leaves_the_plant_at_its_safe_input_and_restarts_warm() {
    require_isolation();
    let dir = tempfile::tempdir().unwrap();
    let domain = 71;
    let cfg = write(dir.path(), "uni.yaml", &config_text("unicycle"));
    let timeout = knr::config::Config::load(&cfg)
        .unwrap()
        .plant
        .command_timeout_s;
    let (bag, plant_log) = (dir.path().join("plant.mcap"), dir.path().join("plant.log"));
    let plant = Node::spawn(
        "knr plant",
        domain,
        std::process::Command::new(KNR)
            .args(["plant", "--duration", "50", "--config"])
            .arg(&cfg)
            .arg("--record")
            .arg(&bag),
        &plant_log,
    );
    let model = dir.path().join("autosave.yaml");
    let save = format!("koopman.save_path:={}", model.display());
    let autosave = ["--ros-args", "-p", "koopman.autosave_s:=1.0", "-p", &save];
    let ctl_log = dir.path().join("ctl.log");
    let ctl = controller_with(
        domain,
        &cfg,
        60.0,
        &dir.path().join("s.json"),
        &autosave,
        &ctl_log,
    );
    // exploration takes 15 s; kill it while it tracks the path
    std::thread::sleep(Duration::from_secs(20));
    let now_ns = || {
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_nanos() as u64
    };
    let killed = now_ns();
    ctl.kill();
    assert!(model.exists(), "no autosave:\n{}", tail(&ctl_log));
    std::thread::sleep(Duration::from_secs(3));
    // restart warm from the autosave: it tracks from its first tick
    let restarted = now_ns();
    let warm_sum = dir.path().join("warm.json");
    let warm_log = dir.path().join("warm.log");
    let model_arg = model.to_str().unwrap();
    let warm = controller_with(
        domain,
        &cfg,
        15.0,
        &warm_sum,
        &["--model", model_arg],
        &warm_log,
    );
    assert!(warm.wait(Duration::from_secs(40)), "{}", tail(&warm_log));
    plant.terminate();
    let said = std::fs::read_to_string(&plant_log).unwrap();
    assert_eq!(
        said.matches("no command for plant.command_timeout_s")
            .count(),
        1,
        "{said}"
    );
    let w = summary(&warm_sum);
    let log = std::fs::read_to_string(&warm_log).unwrap();
    eprintln!(
        "warm restart: tracking MSE from the first tick {:.3e}, settled {:.3e}, explore_s {}, tracked {} s of 15",
        f(&w, "tracking_mse"),
        f(&w, "tracking_mse_settled"),
        w["explore_s"],
        w["details"]["track_s"]
    );
    assert!(
        log.contains("phase=Track") && !log.contains("phase=Explore"),
        "{log}"
    );
    // tracking from the first tick: 15 s of the run tracked (a cold start explores for 15 s);
    // the MSE from the first tick holds the drive back to the path's start (the reference
    // restarts with the process), the settled one the tracking
    assert_eq!(f(&w, "explore_s"), 0.0, "{w}");
    assert!(f(&w["details"], "track_s") > 14.0, "{w}");
    assert!(f(&w, "tracking_mse_settled") < 2.5e-4, "{w}");
    let b = knr::record::Bag::open(&bag).unwrap();
    let ch = b.channel("/knr/true_state").unwrap();
    let xs: Vec<(u64, Vec<f64>)> = b
        .on(ch)
        .iter()
        .map(|m| (m.log_time, b.decode::<Float64MultiArray>(m).unwrap().data))
        .collect();
    let at = |t: u64| &xs.iter().find(|(lt, _)| *lt >= t).unwrap().1;
    let dist = |a: &[f64], b: &[f64]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
    let s = |x: f64| (x * 1e9) as u64;
    let moved = dist(at(killed - s(1.0)), at(killed));
    assert!(
        moved > 0.05,
        "tracking, it moved {moved} m in the last second"
    );
    // from the timeout on (and a margin for the last command in flight) to the restart the
    // input is zero
    let still: Vec<&Vec<f64>> = xs
        .iter()
        .filter(|(lt, _)| *lt > killed + s(timeout + 0.5) && *lt < restarted)
        .map(|(_, x)| x)
        .collect();
    assert!(
        still.len() > 100,
        "{} samples after the timeout",
        still.len()
    );
    let drift = still.iter().map(|x| dist(x, still[0])).fold(0.0, f64::max);
    assert!(drift < 1e-9, "the robot still moves: {drift} m");
    let again = dist(at(restarted + s(5.0)), at(restarted + s(6.0)));
    assert!(again > 0.05, "the warm controller did not drive: {again} m");
}

/// An iptables rule in the test's own network namespace (isolated.sh's), removed on drop.
struct Rule(Vec<String>);

impl Rule {
    fn add(spec: &[&str]) -> Rule {
        let spec: Vec<String> = spec.iter().map(|s| s.to_string()).collect();
        let ok = std::process::Command::new("iptables")
            .arg("-A")
            .args(&spec)
            .status()
            .map(|s| s.success())
            .unwrap_or(false);
        assert!(
            ok,
            "iptables -A {spec:?} failed (install_test_deps.sh installs iptables)"
        );
        Rule(spec)
    }

    /// Drop incoming UDP datagrams at random with `probability` (e.g. "0.05").
    fn udp_loss(probability: &str) -> Rule {
        let spec = ["INPUT", "-p", "udp", "-m", "statistic", "--mode", "random"];
        Rule::add(&[&spec[..], &["--probability", probability, "-j", "DROP"]].concat())
    }
}

/// Wait (up to 10 s) until the network interface `name` of this namespace is up (`up`), or
/// gone (`!up`).
fn wait_for_link(name: &str, up: bool) {
    let done = poll(Duration::from_secs(10), Duration::from_millis(20), || {
        let out = std::process::Command::new("ip")
            .args(["-br", "link", "show", name])
            .output()
            .ok()?;
        let is_up =
            out.status.success() && String::from_utf8_lossy(&out.stdout).contains("LOWER_UP");
        let gone = !out.status.success();
        (if up { is_up } else { gone }).then_some(())
    });
    assert!(
        done.is_some(),
        "{name} never came {}",
        if up { "up" } else { "down" }
    );
}

impl Drop for Rule {
    fn drop(&mut self) {
        let _ = std::process::Command::new("iptables")
            .arg("-D")
            .args(&self.0)
            .status();
    }
}

/// Van der Pol over DDS for 45 s under a fault: UDP packets dropped at random (iptables
/// `statistic`, in this namespace only: every DDS datagram, discovery included), three CPU
/// hogs on the two cores for 10 s while it tracks, or the plant on a second host
/// (`launch_scripts/second_host.sh`: a namespace of its own joined to this one by a veth pair,
/// discovery across the link), without and with 5% of the link's UDP datagrams dropped each
/// way. It must keep tracking: the settled MSE within the e2e bound, no state timeout
/// (measured on this VM: none 1.1e-8, 5% 3.0e-8, 20% 9.7e-8, hogs 1.4e-8).
#[test]
fn packet_loss_cpu_hogs_and_a_second_host_keep_the_loop_tracking() {
    require_isolation();
    let dir = tempfile::tempdir().unwrap();
    let cfg = write(dir.path(), "vdp.yaml", &config_text("van_der_pol"));
    // the plant as `knr plant`, on this host or through `second_host.sh` with its arguments
    let run_on = |tag: &str, domain: u16, hogs: bool, host: Option<&[&str]>| {
        let plog = dir.path().join(format!("{tag}_p.log"));
        let plant = match host {
            None => Node::plant(domain, &cfg, 52.0, &plog),
            Some(link) => Node::spawn(
                "knr plant on the second host",
                domain,
                std::process::Command::new(root().join("launch_scripts/second_host.sh"))
                    .args(link)
                    .arg(KNR)
                    .args(["plant", "--duration", "52", "--config"])
                    .arg(&cfg),
                &plog,
            ),
        };
        if let Some(link) = host {
            // this host's end must exist before the controller's participant lists its
            // interfaces, or it neither joins the link's multicast nor advertises its address
            let n = link[link.iter().position(|a| *a == "--link").unwrap() + 1];
            wait_for_link(&format!("knr{n}-a"), true);
        }
        let sum = dir.path().join(format!("{tag}.json"));
        let log = dir.path().join(format!("{tag}_c.log"));
        let ctl = Node::controller(domain, &cfg, 45.0, &sum, &log);
        if hogs {
            std::thread::sleep(Duration::from_secs(28));
            let hog: Vec<std::process::Child> = (0..3)
                .map(|_| {
                    std::process::Command::new("timeout")
                        .args(["10", "sh", "-c", "while :; do :; done"])
                        .spawn()
                        .unwrap()
                })
                .collect();
            for mut h in hog {
                let _ = h.wait();
            }
        }
        assert!(ctl.wait(Duration::from_secs(90)), "{tag}: {}", tail(&log));
        plant.terminate();
        summary(&sum)
    };
    let run = |tag: &str, domain: u16, hogs: bool| run_on(tag, domain, hogs, None);
    // the one-host run and the two second-host runs at once (three pairs, as e2e runs them;
    // the link's loss is in the second host's namespace only), then the faults of this one
    let (base, veth, veth_loss) = std::thread::scope(|s| {
        let base = s.spawn(|| run("none", 72, false));
        let veth = s.spawn(|| run_on("veth", 76, false, Some(&["--link", "1"])));
        let lossy = ["--link", "2", "--loss", "5"];
        let veth_loss = s.spawn(move || run_on("veth_loss5", 77, false, Some(&lossy)));
        let j = |h: std::thread::ScopedJoinHandle<'_, serde_json::Value>| h.join().unwrap();
        (j(base), j(veth), j(veth_loss))
    });
    // the kernel removes a veth pair some time after its far namespace went with the plant;
    // a participant started meanwhile lists the vanishing address and fails to bind a sender
    // to it (EADDRNOTAVAIL, seen once in CI), so the next runs wait for both links to go
    for n in [1, 2] {
        wait_for_link(&format!("knr{n}-a"), false);
    }
    let cases: Vec<(&str, serde_json::Value)> = vec![
        (
            "the plant on a second host (veth), beside the run without faults",
            veth,
        ),
        (
            "second host, 5% of the link's UDP datagrams dropped each way",
            veth_loss,
        ),
        ("5% of UDP packets dropped", {
            let _r = Rule::udp_loss("0.05");
            run("loss5", 73, false)
        }),
        ("20% dropped", {
            let _r = Rule::udp_loss("0.20");
            run("loss20", 74, false)
        }),
        ("three CPU hogs for 10 s", run("hogs", 75, true)),
    ];
    let b = f(&base, "tracking_mse_settled");
    eprintln!(
        "| none | {b:.2e} | {} | {} |",
        base["state_timeouts"], base["missed_ticks"]
    );
    for (what, s) in &cases {
        let m = f(s, "tracking_mse_settled");
        eprintln!(
            "| {what} | {m:.2e} | {} | {} |",
            s["state_timeouts"], s["missed_ticks"]
        );
    }
    for (what, s) in &cases {
        let m = f(s, "tracking_mse_settled");
        // the e2e bound of Van der Pol over DDS (e2e.rs): it tracks as a fault-free run must
        assert!(m < 5e-6, "{what}: settled {m:e} ({b:e} without faults)");
        assert_eq!(s["state_timeouts"], 0, "{what}: {s}");
    }
}
