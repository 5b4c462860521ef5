//! Several controllers in one process on one DDS participant, against several plants in one
//! process (`--instances`): a controller is a value, not a process. Runs inside the private
//! network namespace.

use crate::common::*;
use std::time::Duration;

/// `knr plant --instances 3` and `knr controller --instances 3 --fit-workers 1`: three loops
/// in /knr_0, /knr_1, /knr_2, whose first fits queue for one shared fit thread (their
/// explorations end together); every one tracks, none refuses or misses a state.
#[test]
fn instances_share_a_participant_and_a_fit_pool() {
    require_isolation();
    let dir = tempfile::tempdir().unwrap();
    let domain = 80;
    let text = set_key(&config_text("van_der_pol"), "explore_s", "10.0");
    let cfg = write(dir.path(), "vdp.yaml", &text);
    let plants = Node::spawn(
        "knr plant --instances 3",
        domain,
        std::process::Command::new(KNR)
            .args(["plant", "--instances", "3", "--duration", "40", "--config"])
            .arg(&cfg),
        &dir.path().join("plants.log"),
    );
    let sum = dir.path().join("summary.json");
    let ctl = controller_with(
        domain,
        &cfg,
        30.0,
        &sum,
        &["--instances", "3", "--fit-workers", "1"],
        &dir.path().join("controllers.log"),
    );
    let ok = ctl.wait(Duration::from_secs(60));
    plants.terminate();
    assert!(ok, "{}", tail(&dir.path().join("controllers.log")));
    let s = summary(&sum);
    let fleet = &s["fleet"];
    eprintln!("fleet: {fleet}");
    let instances = s["instances"].as_array().unwrap();
    let names: Vec<&str> = instances
        .iter()
        .map(|i| i["namespace"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["/knr_0", "/knr_1", "/knr_2"]);
    for i in instances {
        let (ns, s) = (&i["namespace"], &i["summary"]);
        let settled = f(s, "tracking_mse_settled");
        eprintln!(
            "{ns}: ticks {}, settled MSE {settled:e}, identifications {}",
            s["ticks"], s["identifications"]
        );
        // measured 1.2e-7 and 1.6e-7 for two controllers in one process; 20x, not 10x: the
        // loops run in real time on a loaded 2-core VM (BENCHMARKS.md saw 1.3e-6 once for one
        // pair). A tick 9 ms late without delay compensation (7.2e-6 in process) fails
        assert!(settled <= 3e-6, "{ns}: {settled:e}");
        assert_eq!(f(s, "rejected_messages"), 0.0, "{ns}");
        assert_eq!(f(s, "state_timeouts"), 0.0, "{ns}");
        assert!(f(&s["identifications"], "accepted") >= 1.0, "{ns}");
    }
    assert_eq!(f(fleet, "instances"), 3.0);
    assert_eq!(f(fleet, "tracking"), 3.0);
}
