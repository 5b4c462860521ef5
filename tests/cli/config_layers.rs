//! Layered parameters: params files and `-p` overrides in ROS 2's precedence.

#[test]
fn layers_follow_ros2_precedence_and_name_their_source() {
    let dir = std::env::temp_dir().join(format!("knr_layers_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let a = dir.join("a.yaml");
    let b = dir.join("b.yaml");
    std::fs::write(
        &a,
        "/**:\n  ros__parameters:\n    controller:\n      alpha: 10.0\n      horizon_s: 0.2\n\
         /other/node:\n  ros__parameters:\n    controller:\n      alpha: 99.0\n",
    )
    .unwrap();
    std::fs::write(
        &b,
        "controller:\n  ros__parameters:\n    controller:\n      alpha: 12.0\n",
    )
    .unwrap();
    let layers = vec![
        knr::config::Layer::File(a.clone()),
        knr::config::Layer::File(b.clone()),
        knr::config::Layer::Param {
            name: "controller.horizon_s".into(),
            value: "0.3".into(),
        },
    ];
    let c = knr::config::Config::load_layers(&layers, Some("/knr/controller")).unwrap();
    assert_eq!(c.controller.alpha, 12.0); // b's bare-name entry beats a's /**
    assert_eq!(c.controller.horizon_s, 0.3); // -p beats the files
                                             // another node sees only /** and its own entry
    let c = knr::config::Config::load_layers(&layers[..1], Some("/other/node")).unwrap();
    assert_eq!(c.controller.alpha, 99.0);
    // a bad -p value is reported against the -p argument
    let mut bad = layers.clone();
    bad.push(knr::config::Layer::Param {
        name: "controller.alpha".into(),
        value: "-1.0".into(),
    });
    let e = knr::config::Config::load_layers(&bad, Some("/knr/controller")).unwrap_err();
    assert!(
        e.file.to_string_lossy().contains("-p controller.alpha"),
        "{e}"
    );
    assert_eq!(e.key, "controller.alpha");
    // and a bad file key against its file
    std::fs::write(
        &b,
        "/**:\n  ros__parameters:\n    controller:\n      alfa: 1.0\n",
    )
    .unwrap();
    let e = knr::config::Config::load_layers(&layers, Some("/knr/controller")).unwrap_err();
    assert_eq!(e.file, b, "{e}");
    assert!(knr::config::node_matches(
        "/**/controller",
        "/a/b/controller"
    ));
    assert!(knr::config::node_matches("/knr/*", "/knr/plant"));
    assert!(!knr::config::node_matches("/knr/*", "/x/plant"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn to_params_round_trips_every_shipped_config() {
    for name in [
        "van_der_pol",
        "overhead_crane",
        "overhead_crane_paper_basis",
        "diff_drive",
    ] {
        let path =
            std::path::PathBuf::from(format!("{}/config/{name}.yaml", env!("CARGO_MANIFEST_DIR")));
        let c = knr::config::Config::load(&path).unwrap();
        let p = c.to_params();
        let back = knr::config::Config::from_params(p.clone(), &path).unwrap();
        assert_eq!(back.to_params(), p, "{name}");
        // a params file of it loads too
        let mut node = serde_yaml_ng::Mapping::new();
        let mut inner = serde_yaml_ng::Mapping::new();
        inner.insert(
            "ros__parameters".into(),
            serde_yaml_ng::Value::Mapping(p.clone()),
        );
        node.insert("/**".into(), serde_yaml_ng::Value::Mapping(inner));
        let text = serde_yaml_ng::to_string(&node).unwrap();
        let again = knr::config::Config::from_str(&text, &path).unwrap();
        assert_eq!(again.to_params(), p, "{name}");
    }
}

#[test]
fn dotted_parameter_names_load_like_nested_ones() {
    let text = "/knr/controller:\n  ros__parameters:\n    controller.alpha: 15.0\n    koopman.gate_margin: 2.0\n    controller:\n      horizon_s: 0.2\n";
    let c = knr::config::Config::from_str(text, std::path::Path::new("dump.yaml")).unwrap();
    assert_eq!(c.controller.alpha, 15.0);
    assert_eq!(c.controller.horizon_s, 0.2);
    assert_eq!(c.koopman.gate_margin, 2.0);
}
