//! Boundary test: the plants reproduce the golden trajectories of shared/golden (copied to
//! tests/data) to 1e-9 relative error (1e-12 absolute near zero).

use mako_core::{Plant, PlantConfig, System};
use serde_json::Value;

fn check(file: &str, system: System, masscart: f64) {
    let path = format!("{}/../../tests/data/{file}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let v: Value = serde_json::from_str(&text).unwrap();
    let cases = v["cases"].as_array().unwrap();
    assert!(!cases.is_empty());
    let vec = |v: &Value| -> Vec<f64> { v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect() };
    let mut worst: f64 = 0.0;
    for (ci, case) in cases.iter().enumerate() {
        let params = vec(&case["params"]);
        let cfg = PlantConfig { masscart, ..Default::default() };
        let mut plant = Plant::new(system, Some(&params), cfg).unwrap();
        let x0 = vec(&case["x0"]);
        let us: Vec<f64> = case["u"].as_array().unwrap().iter().flat_map(&vec).collect();
        let xs = plant.simulate(&x0, &us).unwrap();
        let want: Vec<f64> = case["x"].as_array().unwrap().iter().flat_map(&vec).collect();
        assert_eq!(xs.len(), want.len());
        for (i, (a, b)) in xs.iter().zip(&want).enumerate() {
            let err = (a - b).abs();
            let ok = err <= 1e-9 * b.abs() || err <= 1e-12;
            assert!(ok, "{file} case {ci} index {i}: got {a}, want {b}");
            if b.abs() > 1e-12 {
                worst = worst.max(err / b.abs());
            }
        }
    }
    println!("{file}: {} cases, worst relative error {worst:.2e}", cases.len());
}

#[test]
fn cartpole_masscart_14() {
    check("cartpole_masscart_1.4.json", System::Cartpole, 1.4);
}

#[test]
fn cartpole_masscart_10() {
    check("cartpole_masscart_1.0.json", System::Cartpole, 1.0);
}

#[test]
fn grn() {
    check("grn.json", System::Grn, 1.4);
}

#[test]
fn reactor_separator() {
    check("reactor_separator.json", System::ReactorSeparator, 1.4);
}
