//! Runs `examples/trajectory.rs` in-process on short specs.

#[allow(dead_code)]
#[path = "../examples/trajectory.rs"]
mod trajectory;

fn lines(input: &str) -> Vec<serde_json::Value> {
    let mut out = Vec::new();
    trajectory::run(input, &mut out).expect("run succeeds");
    String::from_utf8(out)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn prints_the_initial_state_then_one_line_per_step() {
    let out = lines(r#"{"env":"CartPole-v1","state":[0,0,0.1,0],"actions":[1,[0]]}"#);
    assert_eq!(out.len(), 3);
    assert_eq!(out[0]["state"], serde_json::json!([0.0, 0.0, 0.1, 0.0]));
    // gymnasium 1.4.0 from the same state.
    assert_eq!(out[1]["state"][1].as_f64(), Some(0.19355619172742766));
    assert_eq!(out[2]["t"], 2);
    assert_eq!(out[2]["reward"], 1.0);
    assert_eq!(out[2]["terminated"], false);
}

#[test]
fn applies_the_difficulty_schedule_and_stops_at_the_end() {
    let spec = r#"{"env":"pendulum","state":[1.0,-0.5],"difficulty":[[1,15.0]],
                  "max_episode_steps":3,"actions":[1.5,1.5,0,0,0]}"#;
    let out = lines(spec);
    assert_eq!(out.len(), 4);
    assert_eq!(out[1]["difficulty"], 10.0);
    assert_eq!(out[2]["difficulty"], 15.0);
    assert_eq!(
        out[2]["state"],
        serde_json::json!([1.094726670124969, 1.5384301638934579])
    );
    assert_eq!(out[3]["truncated"], true);
}

#[test]
fn rejects_bad_specs() {
    for bad in [
        "not json",
        r#"{"env":"nope","actions":[]}"#,
        r#"{"env":"acrobot","state":[0],"actions":[]}"#,
        r#"{"env":"acrobot","max_episode_steps":0,"actions":[]}"#,
        r#"{"env":"acrobot","difficulty":[[0,-1]],"actions":[0]}"#,
        r#"{"env":"acrobot","actions":[0],"extra":1}"#,
    ] {
        assert!(trajectory::run(bad, &mut Vec::new()).is_err(), "{bad}");
    }
    // A bad action ends the run with an error line.
    let mut out = Vec::new();
    assert!(trajectory::run(r#"{"env":"acrobot","actions":[0,7]}"#, &mut out).is_err());
    let text = String::from_utf8(out).unwrap();
    assert!(text.lines().last().unwrap().contains("error"));
}
