//! Parameters over the standard `rcl_interfaces` service wire, from a separate process (this
//! test) against a running `knr controller`: list, get, describe, set, refuse. Runs inside the
//! private network namespace.

use crate::common::*;
use ros2_client::parameters::raw;
use ros2_client::rcl_interfaces as rcl;
use ros2_client::ServiceTypeName;

fn double(name: &str, v: f64) -> raw::Parameter {
    raw::Parameter {
        name: name.into(),
        value: knr::ros::params::to_value(&serde_yaml_ng::Value::Number(v.into())),
    }
}

type ParamClients = (
    ros2_client::Client<rcl::ListParametersRequest, rcl::ListParametersResponse>,
    ros2_client::Client<rcl::GetParametersRequest, rcl::GetParametersResponse>,
    ros2_client::Client<rcl::SetParametersRequest, rcl::SetParametersResponse>,
    ros2_client::Client<rcl::DescribeParametersRequest, rcl::DescribeParametersResponse>,
);

/// Clients of a node's list / get / set / describe parameter services.
fn param_clients(node: &mut ros2_client::Node, base: &str) -> ParamClients {
    let t = |n: &str| ServiceTypeName::new("rcl_interfaces", n);
    (
        client(
            node,
            &format!("{base}/list_parameters"),
            t("ListParameters"),
        ),
        client(node, &format!("{base}/get_parameters"), t("GetParameters")),
        client(node, &format!("{base}/set_parameters"), t("SetParameters")),
        client(
            node,
            &format!("{base}/describe_parameters"),
            t("DescribeParameters"),
        ),
    )
}

#[test]
fn parameters_get_set_refuse_over_the_service_wire() {
    require_isolation();
    let dir = tempfile::tempdir().unwrap();
    let domain = 95;
    let cfg = write(dir.path(), "vdp.yaml", &config_text("van_der_pol"));
    let summary = dir.path().join("s.json");
    let ctl = Node::controller(domain, &cfg, 25.0, &summary, &dir.path().join("ctl.log"));

    let (_ctx, mut node) = peer_node(domain, "param_client");
    let (list, get, set, describe) = param_clients(&mut node, "/knr/controller");
    let rt = tokio_rt();
    rt.block_on(async {
        let names = call(
            &list,
            rcl::ListParametersRequest {
                prefixes: vec![],
                depth: 0,
            },
        )
        .await
        .result
        .names;
        eprintln!("{} parameters, e.g. {:?}", names.len(), &names[..5]);
        for n in [
            "controller.alpha",
            "controller.rate_hz",
            "koopman.basis",
            "plant.params.mu",
            "koopman.gate_margin",
        ] {
            assert!(names.iter().any(|x| x == n), "{n} not listed");
        }
        let v = call(
            &get,
            rcl::GetParametersRequest {
                names: vec!["controller.alpha".into(), "koopman.basis".into()],
            },
        )
        .await
        .values;
        assert_eq!(v[0].ptype, raw::ParameterType::DOUBLE);
        assert_eq!(v[0].double_value, 20.0);
        assert_eq!(v[1].ptype, raw::ParameterType::STRING_ARRAY);
        assert_eq!(v[1].string_array[0], "x1");
        let d = call(
            &describe,
            rcl::DescribeParametersRequest {
                names: vec!["controller.alpha".into(), "controller.rate_hz".into()],
            },
        )
        .await
        .values;
        assert!(
            !d[0].read_only && d[0].description.contains("alpha"),
            "{:?}",
            d[0]
        );
        assert!(d[1].read_only);
        // set, refuse (range), refuse (read-only), and the value sticks
        let r = call(
            &set,
            rcl::SetParametersRequest {
                parameter: vec![
                    double("controller.alpha", 15.0),
                    double("controller.alpha", -1.0),
                    double("controller.rate_hz", 50.0),
                ],
            },
        )
        .await
        .results;
        eprintln!(
            "set results: {:?}",
            r.iter()
                .map(|x| (x.successful, x.reason.clone()))
                .collect::<Vec<_>>()
        );
        assert!(r[0].successful);
        assert!(
            !r[1].successful && r[1].reason.contains("positive"),
            "{}",
            r[1].reason
        );
        assert!(
            !r[2].successful && r[2].reason.contains("read-only"),
            "{}",
            r[2].reason
        );
        let v = call(
            &get,
            rcl::GetParametersRequest {
                names: vec!["controller.alpha".into()],
            },
        )
        .await
        .values;
        assert_eq!(v[0].double_value, 15.0);
    });
    ctl.kill();
}

#[test]
fn plant_parameters_are_listed_and_structural_ones_read_only() {
    require_isolation();
    let dir = tempfile::tempdir().unwrap();
    let domain = 94;
    let cfg = write(dir.path(), "vdp.yaml", &config_text("van_der_pol"));
    let plant = Node::plant(domain, &cfg, 20.0, &dir.path().join("plant.log"));
    let (_ctx, mut node) = peer_node(domain, "param_client2");
    let (_, get, set, _) = param_clients(&mut node, "/knr/plant");
    let rt = tokio_rt();
    rt.block_on(async {
        let v = call(
            &get,
            rcl::GetParametersRequest {
                names: vec!["plant.rate_hz".into(), "plant.params.mu".into()],
            },
        )
        .await
        .values;
        assert_eq!(v[0].double_value, 100.0);
        assert_eq!(v[1].double_value, 1.0);
        // the model's parameters change at runtime (issue 11); the rate does not
        let r = call(
            &set,
            rcl::SetParametersRequest {
                parameter: vec![
                    double("plant.rate_hz", 50.0),
                    double("plant.params.mu", 2.0),
                ],
            },
        )
        .await
        .results;
        assert!(
            !r[0].successful && r[0].reason.contains("read-only"),
            "{}",
            r[0].reason
        );
        assert!(r[1].successful, "{}", r[1].reason);
    });
    plant.terminate();
}

/// `ros2 param set` under rmw_cyclonedds_cpp, from a Cyclone DDS peer that speaks rmw_cyclonedds's
/// request/reply mapping (written from its definition in `tests/peers/params_cyclone.py`), and
/// `/parameter_events` as rqt_reconfigure reads it: an accepted change is published with the
/// new value, a refused one is not.
#[test]
fn cyclone_peer_sets_a_parameter_and_sees_the_parameter_event() {
    require_isolation();
    require_cyclonedds();
    let dir = tempfile::tempdir().unwrap();
    let domain = 93;
    let text = insert_after(
        &config_text("van_der_pol"),
        "controller",
        "service_mapping: cyclone",
    );
    let cfg = write(dir.path(), "vdp.yaml", &text);
    let summary = dir.path().join("s.json");
    let ctl = Node::controller(domain, &cfg, 40.0, &summary, &dir.path().join("ctl.log"));
    let out = std::process::Command::new("python3")
        .arg(root().join("tests/peers/params_cyclone.py"))
        .args([
            "--domain",
            &domain.to_string(),
            "--node",
            "/knr/controller",
            "--name",
            "controller.alpha",
            "--values",
            "15,15.5,16,16.5,17",
            "--refuse",
            "-1",
            "--final",
            "12",
        ])
        .output()
        .unwrap();
    let log = dir.path().join("ctl.log");
    ctl.kill();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}\ncontroller: {}",
        String::from_utf8_lossy(&out.stderr),
        tail(&log)
    );
    let v: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    eprintln!("cyclone peer: {v}");
    // get: the config's value, typed double
    assert_eq!(v["initial"], serde_json::json!([20.0]), "{v}");
    assert_eq!(v["initial_type"], serde_json::json!([3]), "{v}");
    // every set before the event was accepted; the event reports the value of the set it
    // followed, from this node, as a change (not new, not deleted)
    for a in v["attempts"].as_array().unwrap() {
        assert_eq!(a["successful"], serde_json::json!([true]), "{v}");
    }
    let first = &v["first_event"];
    assert!(first.is_object(), "no parameter event within 5 sets: {v}");
    let value = v["first_event_for"].as_f64().unwrap();
    assert_eq!(
        first["changed"],
        serde_json::json!([["controller.alpha", 3, value]]),
        "{v}"
    );
    assert_eq!(first["new"], serde_json::json!([]), "{v}");
    assert_eq!(first["deleted"], 0, "{v}");
    assert!(
        first["stamp"].as_f64().unwrap() > 1e9,
        "wall-clock stamp: {v}"
    );
    // refused with the config's reason, and no event for it: the next one is the final value
    assert_eq!(v["refused"][0]["successful"], false, "{v}");
    let reason = v["refused"][0]["reason"].as_str().unwrap();
    assert!(
        reason.contains("controller.alpha") && reason.contains("positive"),
        "{reason}"
    );
    assert_eq!(v["final_set"], serde_json::json!([true]), "{v}");
    let after = v["events_after_refused"].as_array().unwrap();
    let changes: Vec<_> = after
        .iter()
        .filter(|e| e["changed"] != serde_json::json!([]))
        .collect();
    assert_eq!(changes.len(), 1, "{v}");
    assert_eq!(
        changes[0]["changed"],
        serde_json::json!([["controller.alpha", 3, 12.0]]),
        "{v}"
    );
    assert_eq!(v["final"], serde_json::json!([12.0]), "{v}");
    // set_parameters_atomically: one event with both changes
    assert_eq!(v["atomic_set"], true, "{v}");
    let atomic = v["atomic_events"].as_array().unwrap();
    assert_eq!(atomic.len(), 1, "{v}");
    assert_eq!(
        atomic[0]["changed"],
        serde_json::json!([
            ["controller.alpha", 3, 13.0],
            ["controller.damping", 3, 0.002]
        ]),
        "{v}"
    );
}
