//! Parameters over the standard `rcl_interfaces` service wire, from a separate process (this
//! test) against a running `knr controller`: list, get, describe, set, refuse. Runs inside the
//! private network namespace.

mod common;
use common::*;
use ros2_client::parameters::raw;
use ros2_client::rcl_interfaces as rcl;
use ros2_client::{Context, Name, NodeName, NodeOptions, ServiceMapping, ServiceTypeName};

fn double(name: &str, v: f64) -> raw::Parameter {
    raw::Parameter {
        name: name.into(),
        value: knr::ros::params::to_value(&serde_yaml_ng::Value::Number(v.into())),
    }
}

#[test]
fn parameters_get_set_refuse_over_the_service_wire() {
    require_isolation();
    let dir = tempfile::tempdir().unwrap();
    let domain = 95;
    let cfg = write(dir.path(), "vdp.yaml", &config_text("van_der_pol"));
    let summary = dir.path().join("s.json");
    let ctl = Node::controller(domain, &cfg, 25.0, &summary, &dir.path().join("ctl.log"));

    let ctx = Context::with_options(ros2_client::ContextOptions::new().domain_id(domain)).unwrap();
    let mut node = ctx
        .new_node(
            NodeName::new("/", "param_client").unwrap(),
            NodeOptions::new(),
        )
        .unwrap();
    let q = knr::ros::qos::service;
    let t = |n: &str| ServiceTypeName::new("rcl_interfaces", n);
    let name = |n: &str| Name::new("/knr/controller", n).unwrap();
    let m = ServiceMapping::Enhanced;
    let list = node
        .create_client::<rcl::ListParametersRequest, rcl::ListParametersResponse>(
            m,
            &name("list_parameters"),
            &t("ListParameters"),
            q(),
            q(),
        )
        .unwrap();
    let get = node
        .create_client::<rcl::GetParametersRequest, rcl::GetParametersResponse>(
            m,
            &name("get_parameters"),
            &t("GetParameters"),
            q(),
            q(),
        )
        .unwrap();
    let set = node
        .create_client::<rcl::SetParametersRequest, rcl::SetParametersResponse>(
            m,
            &name("set_parameters"),
            &t("SetParameters"),
            q(),
            q(),
        )
        .unwrap();
    let describe = node
        .create_client::<rcl::DescribeParametersRequest, rcl::DescribeParametersResponse>(
            m,
            &name("describe_parameters"),
            &t("DescribeParameters"),
            q(),
            q(),
        )
        .unwrap();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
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
