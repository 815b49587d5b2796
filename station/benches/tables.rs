//! Accuracy and smoke tables on simulator frames with ground truth:
//! `cargo bench -p station --bench tables`.

#[path = "../tests/support/mod.rs"]
mod support;

use sim::scene::camera::Smoke;
use support::*;

fn main() {
    accuracy();
    smoke();
}

fn accuracy() {
    println!("Accuracy, nominal noise (errors against ground truth; worst stick of the frame)");
    println!("sticks  radius_m  length_m  grasp_h_m  found  pos_err_mm  axis_err_deg  min_conf");
    let (mut worst_pos, mut worst_axis) = (0.0f64, 0.0f64);
    let mut seed = 1000;
    for n in 1..=4 {
        for radius in [0.01, 0.02, 0.03, 0.04] {
            for length in [0.5, 1.0, 1.5] {
                // A 0.5 m stick standing on the floor tops out below 0.55 m.
                let (gap, h) = if length < 0.6 {
                    (0.1, 0.40)
                } else {
                    (0.25, GRASP_HEIGHT)
                };
                let sticks: Vec<_> = spread(n)
                    .into_iter()
                    .map(|y| stick(y, radius, length, gap))
                    .collect();
                seed += 1;
                let frame = render(&sticks, &[], Smoke::NONE, seed, h);
                let (found, pos, axis, conf) = match run(&frame) {
                    Ok(out) => {
                        let errs: Vec<(f64, f64)> = out
                            .targets
                            .iter()
                            .filter_map(|t| error_to_truth(t, &frame.truth))
                            .collect();
                        let pos = errs.iter().map(|e| e.0).fold(0.0, f64::max);
                        let axis = errs.iter().map(|e| e.1).fold(0.0, f64::max);
                        let conf = out.targets.iter().map(|t| t.confidence).fold(1.0, f64::min);
                        (out.targets.len(), pos, axis, conf)
                    }
                    Err(_) => (0, f64::NAN, f64::NAN, 0.0),
                };
                worst_pos = worst_pos.max(pos);
                worst_axis = worst_axis.max(axis);
                println!(
                    "{n:>6}  {radius:>8.2}  {length:>8.1}  {h:>9.2}  {found:>2}/{n:<2}  {:>10.1}  {axis:>12.2}  {conf:>8.2}",
                    pos * 1e3
                );
            }
        }
    }
    println!(
        "worst: grasp position {:.1} mm, axis {:.2}°\n",
        worst_pos * 1e3,
        worst_axis
    );
}

fn smoke() {
    const SEEDS: u64 = 10;
    println!("Smoke: two sticks (r 0.02 m, 1.0 m), {SEEDS} frames per density");
    println!(
        "density_1/m  return_share  targets/frame  confident/frame  mean_err_mm  max_err_mm  mean_conf  confident_and_>3cm_off  failed_frames"
    );
    let sticks: Vec<_> = spread(2)
        .into_iter()
        .map(|y| stick(y, 0.02, 1.0, 0.25))
        .collect();
    for density in [0.0, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0] {
        let (mut targets, mut confident, mut bad, mut failed) = (0usize, 0usize, 0usize, 0usize);
        let (mut err_sum, mut err_max, mut conf_sum) = (0.0, 0.0f64, 0.0);
        for seed in 0..SEEDS {
            let frame = render(
                &sticks,
                &[],
                Smoke::everywhere(density),
                2000 + seed,
                GRASP_HEIGHT,
            );
            let Ok(out) = run(&frame) else {
                failed += 1;
                continue;
            };
            for t in &out.targets {
                let (e, _) = error_to_truth(t, &frame.truth).unwrap_or((f64::INFINITY, 0.0));
                targets += 1;
                err_sum += e;
                err_max = err_max.max(e);
                conf_sum += t.confidence;
                if t.confidence >= 0.5 {
                    confident += 1;
                    if e > 0.03 {
                        bad += 1;
                    }
                }
            }
        }
        let per = |x: usize| x as f64 / SEEDS as f64;
        let mean = |x: f64| {
            if targets > 0 {
                x / targets as f64
            } else {
                f64::NAN
            }
        };
        // Round trip to the wall 0.75 m away.
        let share = (-2.0 * density * 0.75f64).exp();
        println!(
            "{density:>11.2}  {share:>12.2}  {:>13.1}  {:>15.1}  {:>11.1}  {:>10.1}  {:>9.2}  {bad:>22}  {failed:>13}",
            per(targets),
            per(confident),
            mean(err_sum) * 1e3,
            err_max * 1e3,
            mean(conf_sum)
        );
    }
}
