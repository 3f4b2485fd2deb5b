// Experiment: VOPR schedules with and without the mocap noise; margin entries and penetrations.
use rayon::prelude::*;
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let n: u64 = args[1].parse().unwrap();
    let noise: bool = args[2] == "noise";
    let fast: bool = args.get(3).is_some_and(|a| a == "fast");
    let base = scenario::Scenario::load("scenarios/paper-experiment.toml").unwrap();
    let res: Vec<(u64, f64)> = (1..=n)
        .into_par_iter()
        .map(|seed| {
            let mut s = system_sim::vopr::Schedule::draw(&base, seed, None);
            if !noise {
                s.scenario.mocap.position_noise_m = 0.0;
                s.scenario.mocap.yaw_noise_rad = 0.0;
            }
            if fast {
                s.cfg.delays = [system_sim::link::Delay::Fixed(0); 4];
                s.cfg.compute_ns = 0;
                s.cfg.compute_jitter_ns = 0;
            }
            let t = system_sim::kernel::run(&s.scenario, &s.cfg, &s.faults);
            let c = system_sim::check::clearance(&s.scenario, &t);
            (seed, c.driven_m)
        })
        .collect();
    let margin = base.safe.margin_m;
    let inside: Vec<&(u64, f64)> = res.iter().filter(|(_, c)| *c < margin - 1e-6).collect();
    let pen = res.iter().filter(|(_, c)| *c < 0.0).count();
    let worst = res.iter().map(|(_, c)| *c).fold(f64::INFINITY, f64::min);
    println!(
        "{n} schedules noise={noise} fast={fast}: inside margin {} (worst clearance {worst:.4} m), penetrations {pen}",
        inside.len()
    );
    for (s, c) in inside.iter().take(10) {
        println!("  seed {s}: {c:.4}");
    }
}
