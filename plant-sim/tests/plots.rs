//! The figures render: every file is written and is a PNG with content.

use controller::ControllerKind;
use plant_sim::offline::simulate;
use plant_sim::plot::render_all;
use scenario::Scenario;

#[test]
fn renders_every_figure_for_the_experiment_scenario() {
    let path = format!("{}/../scenarios/paper-experiment.toml", env!("CARGO_MANIFEST_DIR"));
    let s = Scenario::load(path).unwrap();
    let runs: Vec<_> =
        ControllerKind::ALL.into_iter().map(|k| (k.name().to_string(), simulate(&s, k, 8.0))).collect();
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos();
    let dir = std::env::temp_dir().join(format!("plant-sim-plots-{}-{nanos}", std::process::id()));

    let files = render_all(&s, &runs, &dir).unwrap();

    let mut expected = vec!["path.png".to_string(), "polar.png".to_string()];
    expected.extend(ControllerKind::ALL.map(|k| format!("diagnostics-{}.png", k.name())));
    assert_eq!(files, expected.iter().map(|name| dir.join(name)).collect::<Vec<_>>());
    for file in &files {
        let bytes = std::fs::read(file).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
        assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n"), "{} is not a PNG", file.display());
        assert!(bytes.len() > 10_000, "{} has only {} bytes", file.display(), bytes.len());
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
