//! `~/freeze_learning` (std_srvs/SetBool), `~/save_model` and `~/reset_model`
//! (std_srvs/Trigger) from a separate process against a running controller + plant. Runs
//! inside the private network namespace.

use crate::common::*;
use knr::ros::msgs::{self, ControllerStatus, SetBoolRequest, TriggerRequest, TriggerResponse};
use ros2_client::{Name, QosProfile};
use std::process::Command;
use std::time::{Duration, Instant};

/// The newest status after `wait` (waiting up to 10 s more for a first one).
async fn latest(
    sub: &ros2_client::Subscription<ControllerStatus>,
    wait: Duration,
) -> ControllerStatus {
    let t0 = Instant::now();
    let mut last = None;
    let limit = wait + Duration::from_secs(10);
    poll_async(limit, Duration::from_millis(20), || {
        while let Ok(Some((s, _))) = sub.take() {
            last = Some(s);
        }
        (t0.elapsed() >= wait && last.is_some()).then_some(())
    })
    .await;
    last.expect("no status")
}

#[test]
fn freeze_save_and_reset_the_model() {
    require_isolation();
    let dir = tempfile::tempdir().unwrap();
    let domain = 96;
    let text = set_key(&config_text("van_der_pol"), "explore_s", "5.0");
    let cfg = write(dir.path(), "vdp.yaml", &text);
    let model_file = dir.path().join("saved.yaml");
    let plant = Node::plant(domain, &cfg, 90.0, &dir.path().join("plant.log"));
    let ctl = Node::spawn(
        "knr controller",
        domain,
        Command::new(KNR)
            .args(["controller", "--config"])
            .arg(&cfg)
            .args([
                "--duration",
                "30",
                "--ros-args",
                "-p",
                "koopman.gate_margin:=1.0e9",
                "-p",
            ])
            .arg(format!("koopman.save_path:={}", model_file.display())),
        &dir.path().join("ctl.log"),
    );
    let (_ctx, mut node) = peer_node(domain, "svc_client");
    let base = "/knr/controller";
    let freeze = client::<SetBoolRequest, TriggerResponse>(
        &mut node,
        &format!("{base}/freeze_learning"),
        msgs::types::set_bool(),
    );
    let save = client::<TriggerRequest, TriggerResponse>(
        &mut node,
        &format!("{base}/save_model"),
        msgs::types::trigger(),
    );
    let reset = client::<TriggerRequest, TriggerResponse>(
        &mut node,
        &format!("{base}/reset_model"),
        msgs::types::trigger(),
    );
    let st = node
        .create_topic(
            &Name::new("/knr", "status").unwrap(),
            msgs::types::controller_status(),
            &QosProfile::subscription_default(),
        )
        .unwrap();
    let status = node
        .create_subscription::<ControllerStatus>(&st, Some(QosProfile::subscription_default()))
        .unwrap();
    let rt = tokio_rt();
    rt.block_on(async {
        // track, with refits accepted every second (gate_margin 1e9)
        let t0 = Instant::now();
        loop {
            let s = latest(&status, Duration::from_millis(200)).await;
            if s.phase == 1 && s.model_version >= 2 {
                break;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(20),
                "not tracking with refits"
            );
        }
        let r = call(&freeze, SetBoolRequest { data: true }).await;
        assert!(r.success, "{}", r.message);
        let v0 = latest(&status, Duration::from_millis(100))
            .await
            .model_version;
        let v1 = latest(&status, Duration::from_secs(4)).await.model_version;
        eprintln!("frozen: model version {v0} -> {v1} over 4 s");
        assert_eq!(v0, v1, "no new model while frozen");
        let r = call(&freeze, SetBoolRequest { data: false }).await;
        assert!(r.success);
        let t0 = Instant::now();
        let v2 = loop {
            let v = latest(&status, Duration::from_millis(200))
                .await
                .model_version;
            if v > v1 || t0.elapsed() > Duration::from_secs(20) {
                break v;
            }
        };
        eprintln!(
            "unfrozen: model version {v1} -> {v2} after {:.1} s",
            t0.elapsed().as_secs_f64()
        );
        assert!(v2 > v1, "refits resume");
        let r = call(&save, TriggerRequest::default()).await;
        assert!(r.success, "{}", r.message);
        let text = std::fs::read_to_string(&model_file).unwrap();
        let model = knr::koopman::KoopmanModel::from_yaml(&text).unwrap();
        assert_eq!(model.states, vec!["x1".to_string(), "x2".into()]);
        let r = call(&reset, TriggerRequest::default()).await;
        assert!(r.success);
        // the first status after the reset that says explore (every status before it was
        // tracking); none within 10 s fails
        let t0 = Instant::now();
        let s = loop {
            let s = latest(&status, Duration::from_millis(50)).await;
            if s.phase == 0 || t0.elapsed() > Duration::from_secs(10) {
                break s;
            }
        };
        eprintln!("after reset_model: phase {} ({})", s.phase, s.message);
        assert_eq!(s.phase, 0, "exploring again");
    });
    ctl.kill();

    // a controller warm-started from the saved model in trials mode tracks at once; reset, it
    // explores with trials through the plant's ~/reset_state (it needs that client although
    // it started with a model) and tracks again
    let ctl = Node::spawn(
        "knr controller",
        domain,
        Command::new(KNR)
            .args(["controller", "--config"])
            .arg(&cfg)
            .arg("--model")
            .arg(&model_file)
            .args([
                "--duration",
                "60",
                "--ros-args",
                "-p",
                "koopman.explore_mode:=trials",
                "-p",
                "koopman.trials:=3",
            ]),
        &dir.path().join("ctl2.log"),
    );
    rt.block_on(async {
        let phase_within = |want: u8, secs: u64| {
            let status = &status;
            async move {
                let t0 = Instant::now();
                loop {
                    let s = latest(status, Duration::from_millis(100)).await;
                    if s.phase == want || t0.elapsed() > Duration::from_secs(secs) {
                        return s;
                    }
                }
            }
        };
        let s = phase_within(1, 20).await;
        assert_eq!(s.phase, 1, "warm start tracks: {}", s.message);
        let r = call(&reset, TriggerRequest::default()).await;
        assert!(r.success);
        let s = phase_within(0, 10).await;
        assert_eq!(s.phase, 0, "explores after the reset: {}", s.message);
        // three 2 s trials and the resets between them
        let s = phase_within(1, 40).await;
        eprintln!("warm, reset, trials: phase {} ({})", s.phase, s.message);
        assert_eq!(s.phase, 1, "tracks again after the trials: {}", s.message);
    });
    ctl.kill();
    plant.terminate();
}
