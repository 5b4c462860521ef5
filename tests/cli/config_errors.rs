//! Every bad config in `tests/data/bad_configs/` must fail to load with an error that names
//! the file, the exact key, and says what is wrong; every shipped `config/*.yaml` must load.

use knr::config::{Config, ConfigError};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// (file in tests/data/bad_configs, expected key, substrings the reason must contain)
const CASES: &[(&str, &str, &[&str])] = &[
    // unknown keys / sections
    (
        "unknown_key_controller.yaml",
        "controller.bogus",
        &["unknown field", "bogus"],
    ),
    (
        "unknown_key_plant_first.yaml",
        "plant.modle",
        &["unknown field", "modle"],
    ),
    (
        "unknown_section.yaml",
        "planet",
        &["unknown field", "planet"],
    ),
    (
        "unknown_key_second_node.yaml",
        "controller.gain",
        &["unknown field", "gain"],
    ),
    // vector lengths and values
    (
        "u_min_wrong_length.yaml",
        "controller.u_min",
        &["needs 1 value,", "has 2"],
    ),
    (
        "initial_state_wrong_length.yaml",
        "plant.initial_state",
        &["needs 2 values", "has 3"],
    ),
    (
        "trial_x_min_wrong_length.yaml",
        "koopman.trial_x_min",
        &["needs 4 values", "has 2"],
    ),
    (
        "initial_state_nan.yaml",
        "plant.initial_state[1]",
        &["finite"],
    ),
    (
        "input_gain_wrong_length.yaml",
        "plant.input_gain",
        &["needs 1 value,", "has 2"],
    ),
    ("input_gain_nan.yaml", "plant.input_gain[0]", &["finite"]),
    (
        "input_gain_not_numbers.yaml",
        "plant.input_gain[0]",
        &["invalid type", "f64"],
    ),
    // expressions
    (
        "basis_unknown_variable.yaml",
        "koopman.basis[2]",
        &["unknown variable", "x3", "column 1"],
    ),
    (
        "basis_unknown_function.yaml",
        "koopman.basis[2]",
        &["unknown function", "sinh", "column 1"],
    ),
    (
        "reference_parse_error.yaml",
        "controller.reference[0]",
        &["column", "expected"],
    ),
    (
        "output_parse_error.yaml",
        "controller.outputs[0]",
        &["column 6", "expected"],
    ),
    (
        "reference_count_mismatch.yaml",
        "controller.reference",
        &["one expression per output (1), has 2"],
    ),
    (
        "reference_uses_state.yaml",
        "controller.reference[0]",
        &["unknown variable", "x1", "column 1"],
    ),
    // numbers
    ("plant_rate_hz_zero.yaml", "plant.rate_hz", &["positive"]),
    (
        "controller_alpha_negative.yaml",
        "controller.alpha",
        &["positive", "-20"],
    ),
    ("ridge_negative.yaml", "koopman.ridge", &["non-negative"]),
    ("substeps_zero.yaml", "plant.substeps", &["at least 1"]),
    ("seed_negative.yaml", "sim.seed", &["non-negative"]),
    // plant
    (
        "unknown_plant_model.yaml",
        "plant.model",
        &["unknown model", "lorenz", "van_der_pol"],
    ),
    (
        "unknown_plant_param.yaml",
        "plant.params.nu",
        &["unknown parameter", "van_der_pol"],
    ),
    (
        "plant_param_non_positive.yaml",
        "plant.params.l",
        &["positive"],
    ),
    (
        "states_for_builtin.yaml",
        "plant.states",
        &["only for model: ode"],
    ),
    (
        "ode_dynamics_count.yaml",
        "plant.dynamics",
        &["one expression per state (2), has 1"],
    ),
    ("ode_missing_dynamics.yaml", "plant.dynamics", &["required"]),
    (
        "ode_state_t.yaml",
        "plant.states[1]",
        &["\"t\"", "reserved"],
    ),
    (
        "ode_state_pi.yaml",
        "plant.states[0]",
        &["\"pi\"", "reserved"],
    ),
    (
        "ode_input_is_state.yaml",
        "plant.inputs",
        &["\"v\"", "also a state"],
    ),
    (
        "ode_dynamics_unknown_variable.yaml",
        "plant.dynamics[1]",
        &["unknown variable", "'k'", "column 5"],
    ),
    // basis structure
    (
        "basis_not_states_first.yaml",
        "koopman.basis[0]",
        &["must be the states", "function 0"],
    ),
    // boxes
    (
        "u_min_ge_u_max.yaml",
        "controller.u_min[0]",
        &["below", "controller.u_max[0]"],
    ),
    (
        "trial_x_min_gt_max.yaml",
        "koopman.trial_x_min[1]",
        &["at most", "koopman.trial_x_max[1]"],
    ),
    // wrong types
    (
        "wrong_type_string_for_number.yaml",
        "controller.alpha",
        &["invalid type", "fast"],
    ),
    (
        "wrong_type_scalar_for_vector.yaml",
        "controller.u_min",
        &["invalid type"],
    ),
    (
        "wrong_type_vector_element.yaml",
        "controller.u_max[1]",
        &["invalid type", "big"],
    ),
    (
        "wrong_type_float_for_count.yaml",
        "sim.runs",
        &["invalid type", "2.5"],
    ),
    ("section_is_list.yaml", "controller", &["invalid type"]),
    // enumerations
    (
        "explore_mode_bad.yaml",
        "koopman.explore_mode",
        &["\"random\"", "free, trials"],
    ),
    (
        "variant_bad.yaml",
        "koopman.variant",
        &["\"euler\"", "discrete, continuous"],
    ),
    (
        "nr_derivative_bad.yaml",
        "controller.nr_derivative",
        &["\"analytic\"", "finite_difference, sensitivity"],
    ),
    // run-time behaviour keys (README: Topics, Timing, Safety, Refit)
    (
        "qos_reliability_bad.yaml",
        "qos.state.reliability",
        &["\"sometimes\"", "reliable, best_effort"],
    ),
    (
        "qos_durability_bad.yaml",
        "qos.model.durability",
        &["\"persistent\"", "volatile, transient_local"],
    ),
    (
        "qos_depth_zero.yaml",
        "qos.command.depth",
        &["1..=10000", "is 0"],
    ),
    (
        "qos_unknown_topic.yaml",
        "qos.clock",
        &["unknown field", "clock"],
    ),
    (
        "trigger_bad.yaml",
        "controller.trigger",
        &["\"event\"", "timer, state"],
    ),
    (
        "safe_command_bad.yaml",
        "controller.safe_command",
        &["\"brake\"", "zero, hold"],
    ),
    (
        "state_filter_bad.yaml",
        "controller.state_filter",
        &["\"ekf\"", "none, kalman"],
    ),
    (
        "filter_process_std_zero.yaml",
        "controller.filter_process_std[1]",
        &["positive", "is 0"],
    ),
    (
        "filter_measurement_std_negative.yaml",
        "controller.filter_measurement_std[1]",
        &["non-negative", "-0.01"],
    ),
    (
        "gate_margin_zero.yaml",
        "koopman.gate_margin",
        &["positive", "is 0"],
    ),
    (
        "gate_max_condition_negative.yaml",
        "koopman.gate_max_condition",
        &["positive", "-1000000000000"],
    ),
    (
        "window_s_zero.yaml",
        "koopman.window_s",
        &["positive", "is 0"],
    ),
    (
        "validation_s_negative.yaml",
        "koopman.validation_s",
        &["positive", "is -2"],
    ),
    // file structure
    ("malformed_yaml.yaml", "(yaml)", &["line"]),
    ("duplicate_key.yaml", "(yaml)", &["duplicate", "alpha"]),
    ("empty.yaml", "(top)", &["empty"]),
    ("comments_only.yaml", "(top)", &["empty"]),
    ("top_is_list.yaml", "(top)", &["mapping"]),
    (
        "missing_ros_parameters.yaml",
        "/**",
        &["missing ros__parameters"],
    ),
    (
        "missing_ros_parameters_wrapper.yaml",
        "/**.plant",
        &["ros__parameters"],
    ),
    ("node_entry_null.yaml", "/**", &["ros__parameters"]),
    // message adapters
    (
        "io_state_field_bad.yaml",
        "io.state.fields[1]",
        &[
            "yaw(pose.orientation)",
            "not a field of nav_msgs/msg/Odometry",
        ],
    ),
    (
        "io_state_fields_missing.yaml",
        "io.state.fields",
        &["required for sensor_msgs/msg/JointState"],
    ),
    (
        "io_command_fields_count.yaml",
        "io.command.fields",
        &["needs 1 field path (one per input)", "has 2"],
    ),
    (
        "io_reference_type_bad.yaml",
        "io.reference.type",
        &["JointTrajectroy", "trajectory_msgs/msg/JointTrajectory"],
    ),
];

fn bad_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/bad_configs")
}

fn yaml_files(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "yaml" || x == "yml"))
        .collect();
    v.sort();
    v
}

/// Files checked by their own test (kept out of the table so a failure there is self-explaining).
const SEPARATE: &[&str] = &["basis_shorter_than_states.yaml"];

/// Load one bad file and compare the error with the expectation; `Err` describes the mismatch.
fn check(name: &str, key: &str, needles: &[&str]) -> Result<(), String> {
    let path = bad_dir().join(name);
    if !path.is_file() {
        return Err(format!("{name}: missing test file {}", path.display()));
    }
    let e: ConfigError = match std::panic::catch_unwind(|| Config::load(&path)) {
        Err(panic) => {
            let msg = panic
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default();
            return Err(format!(
                "{name}: Config::load PANICKED ({msg}), expected an error at {key}"
            ));
        }
        Ok(Ok(_)) => return Err(format!("{name}: loaded OK, expected an error at {key}")),
        Ok(Err(e)) => e,
    };
    let mut problems = Vec::new();
    if e.file != path {
        problems.push(format!("file is {}", e.file.display()));
    }
    if e.key != key {
        problems.push(format!("key is {:?}, expected {key:?}", e.key));
    }
    for n in needles {
        if !e.reason.contains(n) {
            problems.push(format!("reason lacks {n:?}"));
        }
    }
    if e.to_string() != format!("{}: {}: {}", path.display(), e.key, e.reason) {
        problems.push(format!("Display is {:?}", e.to_string()));
    }
    if problems.is_empty() {
        Ok(())
    } else {
        Err(format!("{name}: {}\n    error: {e}", problems.join("; ")))
    }
}

#[test]
fn bad_configs_fail_with_file_key_and_reason() {
    let failures: Vec<String> = CASES
        .iter()
        .filter_map(|&(name, key, needles)| check(name, key, needles).err())
        .collect();
    assert!(
        failures.is_empty(),
        "{} of {} cases failed:\n{}",
        failures.len(),
        CASES.len(),
        failures.join("\n")
    );
}

/// A basis with fewer functions than states must be a config error, not a panic
/// (it once panicked indexing past the end of the basis).
#[test]
fn basis_shorter_than_states_is_an_error_not_a_panic() {
    if let Err(f) = check(
        "basis_shorter_than_states.yaml",
        "koopman.basis",
        &["has 1 function", "the first 2 must be the states"],
    ) {
        panic!("{f}");
    }
}

#[test]
fn every_bad_config_file_is_in_the_table() {
    let listed: BTreeSet<&str> = CASES
        .iter()
        .map(|c| c.0)
        .chain(SEPARATE.iter().copied())
        .collect();
    assert_eq!(
        listed.len(),
        CASES.len() + SEPARATE.len(),
        "a file is listed twice"
    );
    let orphans: Vec<String> = yaml_files(&bad_dir())
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .filter(|n| !listed.contains(n.as_str()))
        .collect();
    assert!(
        orphans.is_empty(),
        "files without a table entry: {orphans:?}"
    );
}

#[test]
fn missing_file_is_reported_as_file_error() {
    let path = bad_dir().join("does_not_exist.yaml");
    let e = Config::load(&path).unwrap_err();
    assert_eq!(e.file, path);
    assert_eq!(e.key, "(file)");
    assert!(!e.reason.is_empty());
}

#[test]
fn every_shipped_config_loads() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("config");
    let files = yaml_files(&dir);
    assert!(!files.is_empty(), "no config/*.yaml found");
    let errors: Vec<String> = files
        .iter()
        .filter_map(|p| match Config::load(p) {
            Ok(c) => {
                assert_eq!(c.source, *p);
                None
            }
            Err(e) => Some(e.to_string()),
        })
        .collect();
    assert!(
        errors.is_empty(),
        "shipped configs failed to load:\n{}",
        errors.join("\n")
    );
}

/// An empty section (`controller:` with nothing under it, i.e. YAML null) means "all defaults".
#[test]
fn empty_section_means_defaults() {
    let text = "/**:\n  ros__parameters:\n    controller:\n    sim:\n      runs: 3\n";
    let c = Config::from_str(text, Path::new("inline.yaml")).unwrap();
    assert_eq!(c.controller.alpha, 20.0);
    assert_eq!(c.sim.runs, 3);
}

/// What a user sees: each bad file given to `knr controller` and `knr plant` stops the node
/// before it starts, with exactly one line that names the file, the key and the reason.
#[test]
fn each_bad_config_stops_both_nodes_with_one_line() {
    let mut failures = Vec::new();
    for &(name, key, needles) in CASES {
        let path = bad_dir().join(name);
        // its bad entry is for the node knr_controller (other nodes ignore it, as in rcl)
        let rename: &[&str] = match name {
            "unknown_key_second_node.yaml" => &["--ros-args", "-r", "__node:=knr_controller"],
            _ => &[],
        };
        for node in ["controller", "plant"] {
            let mut args: Vec<&std::ffi::OsStr> = [node, "--duration", "1", "--config"]
                .into_iter()
                .map(std::ffi::OsStr::new)
                .collect();
            args.push(path.as_os_str());
            args.extend(rename.iter().map(std::ffi::OsStr::new));
            let ok = match crate::one_error_line(&bad_dir(), &args) {
                Ok(line) => {
                    line.contains(&path.display().to_string())
                        && line.contains(key)
                        && needles.iter().all(|n| line.contains(n))
                }
                Err(_) => false,
            };
            if !ok {
                let out = crate::one_error_line(&bad_dir(), &args);
                failures.push(format!("{node} {name}: {out:?}"));
            }
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {}:\n{}",
        failures.len(),
        2 * CASES.len(),
        failures.join("\n")
    );
}
