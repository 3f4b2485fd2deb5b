// Debug aid: the commands and daemon events of one VOPR schedule around an instant.
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let seed: u64 = args[1].parse().unwrap();
    let keep: Vec<usize> = args[2].split(',').map(|x| x.parse().unwrap()).collect();
    let at: f64 = args[3].parse().unwrap();
    let span: f64 = args.get(4).map_or(0.05, |s| s.parse().unwrap());
    let base = scenario::Scenario::load("scenarios/paper-experiment.toml").unwrap();
    let mut s = system_sim::vopr::Schedule::draw(&base, seed, Some(&keep));
    if let Ok(f) = std::env::var("FAULTS") {
        s = system_sim::vopr::Schedule {
            scenario: base.clone(),
            cfg: system_sim::config::SimConfig { duration_ns: 4_000_000_000, ..Default::default() },
            faults: system_sim::schedule::parse(&f).unwrap(),
            seed: 1,
        };
    }
    if std::env::var("CLEAN").is_ok() {
        s.scenario.mocap.position_noise_m = 0.0;
        s.scenario.mocap.yaw_noise_rad = 0.0;
        s.cfg.delays = [system_sim::link::Delay::Fixed(0); 4];
        s.cfg.compute_ns = 0;
        s.cfg.compute_jitter_ns = 0;
    }
    println!("faults {}", system_sim::schedule::to_text(&s.faults));
    let t = system_sim::kernel::run(&s.scenario, &s.cfg, &s.faults);
    let lo = ((at - span) * 1e9) as u64;
    let hi = ((at + span) * 1e9) as u64;
    for c in t.commands.iter().filter(|c| c.publish_time_ns >= lo && c.publish_time_ns <= hi) {
        println!(
            "cmd {:.6} seq {} mode {} reason {} region {} frame {} cap {:.6} recv {:.6} tau {:.3} {:.3}",
            c.publish_time_ns as f64 * 1e-9,
            c.seq,
            c.mode,
            c.stop_reason,
            c.region,
            c.pose_frame,
            c.pose_capture_time_ns as f64 * 1e-9,
            c.pose_receive_time_ns as f64 * 1e-9,
            c.tau_l,
            c.tau_r
        );
    }
    for (a, st) in t.feedback_taken.iter().filter(|(a, _)| *a >= lo && *a <= hi) {
        println!("fb taken {:.6} stamp {:.6}", *a as f64 * 1e-9, *st as f64 * 1e-9);
    }
    for e in &t.daemon_events {
        if let daemon::events::Telemetry::Transition { from, to, reason, at_ns } = e {
            if *at_ns >= lo && *at_ns <= hi {
                println!("transition {:.6} {:?}->{:?} {:?}", *at_ns as f64 * 1e-9, from, to, reason);
            }
        }
    }
    for e in &t.daemon_events {
        if let daemon::events::Telemetry::Rejected { frame, reason, capture_ns, at_ns } = e {
            if *at_ns >= lo && *at_ns <= hi {
                println!(
                    "rejected {:.6} frame {} cap {:.6} {:?}",
                    *at_ns as f64 * 1e-9,
                    frame,
                    *capture_ns as f64 * 1e-9,
                    reason
                );
            }
        }
    }
    if std::env::var("TRUTH").is_ok() {
        for st in t.truth.iter().filter(|x| x.time_ns >= lo && x.time_ns <= hi && x.seq % 5 == 0) {
            let c = s
                .scenario
                .obstacles
                .iter()
                .map(|o| (st.x - o.x_m).hypot(st.y - o.y_m) - o.radius_m)
                .fold(f64::INFINITY, f64::min);
            println!(
                "truth {:.6} x {:.4} y {:.4} v {:.4} w {:.4} clear {:.4}",
                st.time_ns as f64 * 1e-9,
                st.x,
                st.y,
                st.v,
                st.omega,
                c
            );
        }
    }
    for (tt, p, l) in &t.life {
        println!("life {:.6} {:?} {:?}", *tt as f64 * 1e-9, p, l);
    }
}
