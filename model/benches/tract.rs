//! tract fp32 vs tract int8 on the exported models, same inputs, same process.
//!
//! `cargo bench -p democap-model --bench tract -- [MODEL.onnx ...]` (default: the shipped
//! `model/democap-fp32.onnx` and `model/democap-int8.onnx`) prints, per model, the median and
//! p90 time of one `infer` (both views) over 200 runs on inputs rendered from stored fixtures
//! (`model/fixtures/`), on one thread and with tract's matrix products on two. Results go to
//! docs/benchmarks.md.

use std::hint::black_box;
use std::path::{Path, PathBuf};
use std::time::Instant;

use democap_model::{INPUT_LEN, PoseModel};

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let paths: Vec<PathBuf> = if args.is_empty() {
        vec![
            root.join("democap-fp32.onnx"),
            root.join("democap-int8.onnx"),
        ]
    } else {
        args.iter().map(PathBuf::from).collect()
    };
    let inputs = match std::fs::read(root.join("fixtures/inputs.npy"))
        .map_err(|e| e.to_string())
        .and_then(|b| democap_tools::npy::decode_f32(&b))
    {
        Ok((_, data)) => data
            .chunks_exact(INPUT_LEN)
            .map(<[f32]>::to_vec)
            .collect::<Vec<_>>(),
        Err(e) => {
            eprintln!("model/fixtures/inputs.npy: {e}; timing on zero views");
            vec![vec![0.0; INPUT_LEN]]
        }
    };
    println!("| model | runtime | threads | median (ms) | p90 (ms) | runs |");
    println!("|---|---|---:|---:|---:|---:|");
    for (path, threads) in paths.iter().flat_map(|p| [(p, 1), (p, 2)]) {
        let mut model = match PoseModel::load(path, None, None) {
            Ok(m) => m,
            Err(e) => {
                eprintln!("{e}");
                std::process::exit(66);
            }
        };
        if let Err(e) = model.set_threads(threads, None) {
            eprintln!("{e}");
            std::process::exit(70);
        }
        let k = model.keypoints();
        let mut kp = vec![[0.0f32; 3]; k];
        let mut cf = vec![0.0f32; k];
        for input in inputs.iter().take(10) {
            let _ = model.infer(input, &mut kp, &mut cf);
        }
        let mut samples: Vec<f64> = (0..200)
            .map(|i| {
                let input = &inputs[i % inputs.len()];
                let t = Instant::now();
                let r = model.infer(input, &mut kp, &mut cf);
                let dt = t.elapsed().as_secs_f64() * 1e3;
                black_box(r.is_ok());
                dt
            })
            .collect();
        samples.sort_unstable_by(f64::total_cmp);
        println!(
            "| {} | tract | {threads} | {:.2} | {:.2} | {} |",
            path.file_name()
                .map(|n| n.to_string_lossy())
                .unwrap_or_default(),
            samples[samples.len() / 2],
            samples[samples.len() * 9 / 10],
            samples.len()
        );
    }
}
