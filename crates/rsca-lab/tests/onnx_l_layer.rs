//! A sweep config's `l_layer = { onnx = … }`: pre-training uses the file's policy (no
//! distillation), a missing file is a typed error.

use rsca_core::policy::LPolicy;
use rsca_lab::LabError;
use rsca_lab::config::{LabLLayer, SweepConfig};
use rsca_lab::pretrain::pretrain;

#[test]
fn the_toml_form_is_a_one_key_table() {
    let mut c = SweepConfig::default();
    assert_eq!(c.l_layer, LabLLayer::Distill);
    c.l_layer = LabLLayer::Onnx("policy.onnx".into());
    let text = c.to_toml();
    let written = SweepConfig::from_toml("l_layer = { onnx = \"policy.onnx\" }\n").unwrap();
    assert_eq!(written.l_layer, c.l_layer);
    assert_eq!(SweepConfig::from_toml(&text).unwrap(), c);
    let parsed = SweepConfig::from_toml("l_layer = \"distill\"\n").unwrap();
    assert_eq!(parsed.l_layer, LabLLayer::Distill);
}

#[test]
fn pretraining_with_an_onnx_file_uses_it_and_distils_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("pi.onnx");
    std::fs::write(&path, rsca_onnx::fixture::cartpole_mlp()).unwrap();
    let mut c = SweepConfig::default().quick();
    c.pretrain.transitions = 1_000;
    c.pretrain.calibration_steps = 200;
    c.agent.ensemble.max_epochs = 2;
    c.l_layer = LabLLayer::Onnx(path.to_string_lossy().into_owned());
    let c = c.resolved().unwrap();
    let pre = pretrain(&c, 0).unwrap();
    assert!(matches!(pre.policy, LPolicy::External(_)));
    assert_eq!(pre.report.distill_pairs, 0);
    assert!(pre.report.l_layer_nominal_return > 0.0);

    let mut missing = c.clone();
    missing.l_layer = LabLLayer::Onnx(dir.path().join("nope.onnx").to_string_lossy().into());
    let e = pretrain(&missing, 0).map(|_| ()).unwrap_err();
    assert!(matches!(e, LabError::Onnx(_)), "{e}");
    assert!(e.to_string().starts_with("onnx missing:"), "{e}");
}
