//! Per-op time profile of a model in tract: `cargo run --release -p democap-model --example profile -- MODEL.onnx`.

use std::collections::BTreeMap;
use std::time::Instant;

use tract_onnx::prelude::*;

fn main() -> TractResult<()> {
    let path = std::env::args()
        .nth(1)
        .ok_or_else(|| anyhow::anyhow!("usage: profile MODEL.onnx"))?;
    // The kernels the firmware runs: PoseModel::load keeps tract's AMX kernel off.
    democap_model::keep_off_amx_int8();
    let plan = tract_onnx::onnx()
        .model_for_path(&path)?
        .with_input_fact(0, f32::fact([2, 1, 160, 160]).into())?
        .into_optimized()?
        .into_runnable()?;
    // The matrix-product kernels tract chose (from each OptMatMul's `mmm: [...]`).
    let mut kernels: BTreeMap<String, usize> = BTreeMap::new();
    for node in plan.model().nodes() {
        if let Some(names) = democap_model::mmm_kernels(&format!("{:?}", node.op())) {
            *kernels.entry(names.to_string()).or_default() += 1;
        }
    }
    let mut state = plan.spawn()?;
    let input = Tensor::zero::<f32>(&[2, 1, 160, 160])?;
    let mut totals: BTreeMap<String, (f64, usize)> = BTreeMap::new();
    let runs = 50;
    for i in 0..runs + 5 {
        let mut local: Vec<(String, f64)> = Vec::new();
        state.run_plan_with_eval(tvec!(input.clone().into_tvalue()), |ctx, st, node, inp| {
            let t = Instant::now();
            let r = tract_core::plan::eval(ctx, st, node, inp);
            local.push((
                node.op().name().to_string(),
                t.elapsed().as_secs_f64() * 1e3,
            ));
            r
        })?;
        if i >= 5 {
            for (k, v) in local {
                let e = totals.entry(k).or_default();
                e.0 += v;
                e.1 += 1;
            }
        }
    }
    let mut rows: Vec<_> = totals.into_iter().collect();
    rows.sort_by(|a, b| b.1.0.total_cmp(&a.1.0));
    let total: f64 = rows.iter().map(|r| r.1.0).sum::<f64>() / runs as f64;
    println!("{path}: {total:.2} ms per run; matmul kernels: {kernels:?}");
    for (name, (ms, n)) in rows.iter().take(12) {
        println!(
            "{:>8.3} ms  {:>4} nodes  {name}",
            ms / runs as f64,
            n / runs
        );
    }
    Ok(())
}
