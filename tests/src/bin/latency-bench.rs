//! `latency-bench --duration 30 --json FILE`: latency, jitter and CPU of the running system, and
//! of three baselines measured in the same run (see docs/benchmarks.md).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::{Parser, Subcommand};
use scenario::Scenario;
use serde_json::json;
use tests::latency::analysis::{self, Stats};
use tests::latency::cpu::CpuWindow;
use tests::latency::relay::{self, RelayArgs, Role, Transport};
use tests::latency::{RunData, Trace, odrive_run, plot, system_run};
use tests::system::{Harness, bins, workspace};

#[derive(Parser)]
#[command(about = "Latency, jitter and CPU of the running system against iceoryx2/UDS/UDP baselines")]
struct Cli {
    #[command(subcommand)]
    relay: Option<RelayCommand>,
    /// Seconds of measurement for the system and for each baseline.
    #[arg(long, default_value_t = 30.0)]
    duration: f64,
    #[arg(long, default_value = "scenarios/paper-experiment.toml")]
    scenario: PathBuf,
    /// The daemon's (and the relay's) wait strategy: block or spin-then-block.
    #[arg(long, default_value = "block")]
    wait_strategy: String,
    /// The bridge's (and the baseline source's) busy-wait before each frame [us]; default: the
    /// scenario's `mocap.spin_before_due_us`.
    #[arg(long)]
    bridge_spin_us: Option<f64>,
    /// Then the system with the wheels behind the emulated ODrive, as long: what the serial path
    /// adds. `none` to skip.
    #[arg(long, default_value = "scenarios/odrive-emulated.toml")]
    odrive_scenario: String,
    #[arg(long)]
    json: Option<PathBuf>,
    /// The figure; default: next to the JSON, same name with .png.
    #[arg(long)]
    png: Option<PathBuf>,
}

#[derive(Subcommand)]
enum RelayCommand {
    /// One process of a baseline (started by the benchmark itself).
    #[command(hide = true)]
    Relay {
        #[arg(long)]
        transport: Transport,
        #[arg(long)]
        role: Role,
        #[arg(long)]
        dir: PathBuf,
        #[arg(long)]
        rate: f64,
        #[arg(long)]
        duration: f64,
        #[arg(long)]
        spin_window_us: f64,
        #[arg(long)]
        tick_us: f64,
        #[arg(long)]
        pacing_spin_us: f64,
    },
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    if let Some(RelayCommand::Relay {
        transport,
        role,
        dir,
        rate,
        duration,
        spin_window_us,
        tick_us,
        pacing_spin_us,
    }) = cli.relay
    {
        let _process = ipc_types::process::Process::start();
        return relay::run(&RelayArgs {
            transport,
            role,
            dir,
            rate_hz: rate,
            duration_s: duration,
            spin_window_ns: (spin_window_us * 1e3) as u64,
            tick_ns: (tick_us * 1e3) as u64,
            pacing_spin_ns: (pacing_spin_us * 1e3) as u64,
        });
    }
    let scenario_path = workspace().join(&cli.scenario);
    let mut s = Scenario::load(&scenario_path)?;
    if let Some(spin) = cli.bridge_spin_us {
        s.mocap.spin_before_due_us = spin;
    }
    let wait: scenario::WaitStrategy = cli.wait_strategy.parse().map_err(anyhow::Error::msg)?;
    anyhow::ensure!(
        s.mocap.latency_ms == 0.0,
        "the comparison needs the simulated capture latency at 0 (mocap.latency_ms)"
    );
    bins();
    let duration = Duration::from_secs_f64(cli.duration);

    // The machine's own stalls over the whole benchmark, reported beside its figures.
    let probe_priority = s.realtime.for_process(scenario::RtProcess::StallProbe).fifo_priority;
    let probe = stall_probe::Probe::start(stall_probe::Config {
        fifo_priority: probe_priority,
        ..Default::default()
    });
    eprintln!("system: {} s on {} ({})", cli.duration, cli.scenario.display(), cli.wait_strategy);
    let run_system = |name: &str, record: bool| {
        system_run::run(
            &Harness::new(name),
            &scenario_path,
            &cli.wait_strategy,
            s.mocap.spin_before_due_us,
            duration,
            record,
        )
    };
    let (system, _) = run_system("bench-system", false)?;
    eprintln!("system with the recorder: {} s", cli.duration);
    let (recorded, recorder) = run_system("bench-recorded", true)?;
    let mut floors = Vec::new();
    for t in Transport::ALL {
        eprintln!("baseline {}: {} s", t.name(), cli.duration);
        let spin_us =
            if wait == scenario::WaitStrategy::SpinThenBlock { s.daemon.spin_window_us } else { 0.0 };
        floors.push((t, run_relay(t, &s, cli.duration, spin_us)?));
    }

    let odrive = if cli.odrive_scenario == "none" {
        serde_json::Value::Null
    } else {
        eprintln!("system on the emulated ODrive: {} s on {}", cli.duration, cli.odrive_scenario);
        odrive_run::run(&Harness::new("bench-odrive"), &workspace().join(&cli.odrive_scenario), duration)?
    };

    let stalls = probe.finish();
    let rate = s.timing.control_rate_hz;
    let (e2e, hops) = analysis::latencies(&system.traces);
    let (period, series) = analysis::period_error(&system.traces, rate);
    let floor = |t: Transport| {
        let run = &floors.iter().find(|(f, _)| *f == t).unwrap().1;
        let (e2e, hops) = analysis::latencies(&run.traces);
        (e2e, hops, run)
    };
    let (iox, iox_hops, iox_run) = floor(Transport::Iceoryx2);
    let (uds, uds_hops, uds_run) = floor(Transport::Uds);
    let (udp, udp_hops, udp_run) = floor(Transport::Udp);
    let cpu = |run: &RunData| {
        run.cpu_percent.iter().map(|(n, c)| (n.clone(), json!(c))).collect::<serde_json::Map<_, _>>()
    };
    let daemon_cpu = system.cpu_percent.iter().find(|(n, _)| n == "daemon").map_or(f64::NAN, |(_, c)| *c);
    let ratio = |a: f64, b: f64| a / b;
    let hop_vs_uds: serde_json::Map<_, _> = hops
        .as_array()
        .iter()
        .zip(uds_hops.as_array())
        .map(|((name, s), (_, u))| {
            (name.to_string(), json!({ "system_p99": s.p99, "uds_p99": u.p99, "ratio": ratio(s.p99, u.p99) }))
        })
        .collect();
    let frames_lost = analysis::frames_lost(&system);
    let recorder = recorder_cost(&system, &recorded, recorder.unwrap_or_default());
    let report = json!({
        "date": chrono_free_date(),
        "machine": analysis::machine(),
        "scenario": cli.scenario,
        "wait_strategy": cli.wait_strategy,
        "bridge_spin_us": s.mocap.spin_before_due_us,
        "duration_s": cli.duration,
        "realtime_profile": s.realtime.enabled,
        "stall_probe": {
            "fifo_applied": stalls.fifo_applied,
            "latency_p99_us": stalls.latency_p99_us,
            "worst_latency_us": stalls.worst_latency_us,
            "stalls_over_1ms": stalls.stalls.len() as u64 + stalls.stalls_not_kept,
        },
        "rate_hz": rate,
        "e2e_us": e2e,
        "hops_us": hops,
        "compute_us": hops.daemon_compute,
        "period_error_us": period,
        "floor_iceoryx2_us": iox,
        "floor_uds_us": uds,
        "floor_udp_us": udp,
        "floor_hops_us": { "iceoryx2": iox_hops, "uds": uds_hops, "udp": udp_hops },
        "cpu_percent": {
            "system": cpu(&system), "floor_iceoryx2": cpu(iox_run), "floor_uds": cpu(uds_run), "floor_udp": cpu(udp_run),
        },
        "odrive": odrive,
        "recorder": recorder,
        "frames_sent": system.frames_sent,
        "frames_lost": frames_lost,
        "floor_frames": {
            "iceoryx2": { "sent": iox_run.frames_sent, "lost": analysis::frames_lost(iox_run) },
            "uds": { "sent": uds_run.frames_sent, "lost": analysis::frames_lost(uds_run) },
            "udp": { "sent": udp_run.frames_sent, "lost": analysis::frames_lost(udp_run) },
        },
        "ratios": {
            "system_e2e_p99_over_floor_iceoryx2_e2e_p99": ratio(e2e.p99, iox.p99),
            "floor_iceoryx2_over_uds_e2e_p99": ratio(iox.p99, uds.p99),
            "floor_iceoryx2_over_udp_e2e_p99": ratio(iox.p99, udp.p99),
            "system_hop_p99_over_uds_hop_p99": hop_vs_uds,
        },
        "goals": {
            "e2e_p99_within_1_5x_iceoryx2_floor": e2e.p99 <= 1.5 * iox.p99,
            // The control step has no counterpart in a do-nothing relay: the transport hops are
            // what UDS could replace.
            "no_transport_hop_slower_than_uds_at_p99": hops
                .as_array()
                .iter()
                .zip(uds_hops.as_array())
                .filter(|((name, _), _)| *name != "daemon_compute")
                .all(|((_, s), (_, u))| s.p99 <= u.p99),
            "daemon_below_3_percent_cpu": daemon_cpu < 3.0,
            "period_error_p99_below_100us": period.p99 < 100.0,
            "no_frames_lost": frames_lost == 0,
        },
    });

    print_table(
        &report,
        e2e,
        &hops,
        [
            (Transport::Iceoryx2, iox, iox_hops),
            (Transport::Uds, uds, uds_hops),
            (Transport::Udp, udp, udp_hops),
        ],
    );
    let json_path = cli.json.unwrap_or_else(|| PathBuf::from("latency-bench.json"));
    std::fs::write(&json_path, serde_json::to_string_pretty(&report)?)
        .with_context(|| format!("writing {}", json_path.display()))?;
    let png = cli.png.unwrap_or_else(|| json_path.with_extension("png"));
    plot::render(
        &png,
        &[("system", e2e), ("iceoryx2 floor", iox), ("UDS floor", uds), ("UDP floor", udp)],
        &series,
    )?;
    println!("wrote {} and {}", json_path.display(), png.display());
    Ok(())
}

/// The loop's figures without and with the recorder beside it (two runs of the same length), the
/// recorder's CPU, and what it recorded of each channel.
fn recorder_cost(without: &RunData, with: &RunData, recorder: serde_json::Value) -> serde_json::Value {
    let figures = |run: &RunData| {
        let (e2e, hops) = analysis::latencies(&run.traces);
        json!({ "e2e_us": e2e, "hops_us": hops, "frames_lost": analysis::frames_lost(run) })
    };
    let recorder_cpu = with.cpu_percent.iter().find(|(n, _)| n == "recorder").map_or(f64::NAN, |(_, c)| *c);
    json!({
        "without": figures(without),
        "with": figures(with),
        "recorder_cpu_percent": recorder_cpu,
        "channels": recorder["channels"],
        "bytes": recorder["bytes"],
        "drain_max_us": recorder["drain_max_us"],
    })
}

/// Runs one baseline: sink, relay, source, each started once the previous one is listening.
fn run_relay(t: Transport, s: &Scenario, duration_s: f64, spin_window_us: f64) -> anyhow::Result<RunData> {
    let h = Harness::new(&format!("bench-{}", t.name()));
    let dir = h.dir.to_str().unwrap().to_string();
    let (rate, duration, spin, tick, pacing) = (
        s.timing.control_rate_hz.to_string(),
        duration_s.to_string(),
        spin_window_us.to_string(),
        (1e6 / s.plant.rate_hz).to_string(),
        s.mocap.spin_before_due_us.to_string(),
    );
    let spawn = |role: &str| {
        let args = [
            "relay",
            "--transport",
            t.name(),
            "--role",
            role,
            "--dir",
            &dir,
            "--rate",
            &rate,
            "--duration",
            &duration,
            "--spin-window-us",
            &spin,
            "--tick-us",
            &tick,
            "--pacing-spin-us",
            &pacing,
        ];
        h.spawn(role, "latency-bench", &args)
    };
    let ready = |role: &str| wait_for(&h.dir.join(format!("{role}.ready")));
    let mut sink = spawn("sink");
    ready("sink")?;
    let mut relay = spawn("relay");
    ready("relay")?;
    let mut source = spawn("source");
    let pids: Vec<(String, u32)> = [("source", &source), ("relay", &relay), ("sink", &sink)]
        .iter()
        .map(|(n, p)| (n.to_string(), p.pid().unwrap_or(0) as u32))
        .collect();
    let cpu = CpuWindow::start(&pids);
    // Sample before the source ends (its /proc entry goes with it).
    std::thread::sleep(Duration::from_secs_f64(duration_s * 0.95));
    let cpu_percent = cpu.finish();
    let limit = Duration::from_secs_f64(duration_s + 30.0);
    let source_status = source.wait(limit);
    anyhow::ensure!(source_status.success(), "baseline {} source failed: {}", t.name(), h.log("source"));
    anyhow::ensure!(relay.wait(limit).success(), "baseline {} relay failed: {}", t.name(), h.log("relay"));
    anyhow::ensure!(sink.wait(limit).success(), "baseline {} sink failed: {}", t.name(), h.log("sink"));

    let sent: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(h.dir.join("source.json"))?)?;
    let mut traces = Vec::new();
    for row in csv::Reader::from_path(h.dir.join("traces.csv"))?.records() {
        let row = row?;
        let f = |i: usize| row[i].parse::<u64>();
        traces.push(Trace {
            frame: f(0)?,
            capture_ns: f(1)?,
            source_publish_ns: f(2)?,
            relay_receive_ns: f(3)?,
            relay_publish_ns: f(4)?,
            sink_receive_ns: f(5)?,
        });
    }
    // The relay keeps no count; what reached the sink reached the relay.
    let frames_delivered = traces.len() as u64;
    Ok(RunData {
        traces,
        frames_sent: sent["frames_sent"].as_u64().unwrap_or(0),
        frames_delivered,
        frames_late: sent["frames_late"].as_u64().unwrap_or(0),
        cpu_percent,
    })
}

fn wait_for(path: &Path) -> anyhow::Result<()> {
    let start = Instant::now();
    while !path.exists() {
        anyhow::ensure!(start.elapsed() < Duration::from_secs(20), "{} never appeared", path.display());
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(())
}

/// Today's date (UTC) from the system clock, without a date crate.
fn chrono_free_date() -> String {
    let days = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs() / 86_400) as i64;
    // Civil from days (Howard Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}-{m:02}-{d:02}")
}

fn print_table(
    report: &serde_json::Value,
    e2e: Stats,
    hops: &analysis::Hops,
    floors: [(Transport, Stats, analysis::Hops); 3],
) {
    let row = |name: &str, s: &Stats| {
        println!(
            "| {name} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} |",
            s.count, s.p50, s.p90, s.p99, s.p999, s.max
        )
    };
    println!("| latency [us] | count | p50 | p90 | p99 | p99.9 | max |");
    println!("|---|---|---|---|---|---|---|");
    row("system end to end (capture -> applied)", &e2e);
    for (name, s) in hops.as_array() {
        row(&format!("system hop: {name}"), &s);
    }
    for (t, s, h) in &floors {
        row(&format!("{} floor end to end", t.name()), s);
        for (name, s) in h.as_array() {
            row(&format!("{} floor hop: {name}", t.name()), &s);
        }
    }
    row(
        "bridge period error |interval - 1/rate|",
        &serde_json::from_value(report["period_error_us"].clone()).unwrap_or_default(),
    );
    let o = &report["odrive"];
    if !o.is_null() {
        println!("| emulated ODrive [us] | count | p50 | p99 | max |");
        println!("|---|---|---|---|---|");
        for (name, key) in [
            ("command publish -> actuator receive", "publish_to_arrival_us"),
            ("actuator receive -> torques written", "command_to_written_us"),
            ("wheels read (3 round trips)", "read_us"),
            ("feedback requested -> published", "request_to_published_us"),
        ] {
            let d = &o[key];
            println!("| {name} | {} | {} | {} | {} |", d["count"], d["p50_us"], d["p99_us"], d["max_us"]);
        }
        println!("emulated ODrive: link {}, cpu {}", o["link"], o["cpu_percent"]);
    }
    let r = &report["recorder"];
    println!("| the loop [us], without / with the recorder | count | p50 | p99 | p99.9 | max |");
    println!("|---|---|---|---|---|---|");
    let stats = |v: &serde_json::Value| -> Stats { serde_json::from_value(v.clone()).unwrap_or_default() };
    let mut rows = vec![("end to end".to_string(), "e2e_us".to_string(), None)];
    rows.extend(
        hops.as_array().iter().map(|(name, _)| (format!("hop: {name}"), "hops_us".to_string(), Some(*name))),
    );
    for (label, key, hop) in rows {
        let pick = |side: &str| {
            let v = &r[side][&key];
            stats(hop.map_or(v, |h| &v[h]))
        };
        let (a, b) = (pick("without"), pick("with"));
        println!(
            "| {label} | {} / {} | {:.1} / {:.1} | {:.1} / {:.1} | {:.1} / {:.1} | {:.1} / {:.1} |",
            a.count, b.count, a.p50, b.p50, a.p99, b.p99, a.p999, b.p999, a.max, b.max
        );
    }
    println!(
        "recorder: cpu {} %, {} bytes, longest pass {} us",
        r["recorder_cpu_percent"], r["bytes"], r["drain_max_us"]
    );
    println!("recorder channels: {}", r["channels"]);
    println!("cpu % of one core: {}", report["cpu_percent"]);
    println!("frames sent {}, lost {}", report["frames_sent"], report["frames_lost"]);
    println!("ratios: {}", report["ratios"]);
    println!("goals: {}", report["goals"]);
}
