use birotor::app;
use clap::{Parser, Subcommand};

/// Emergency flight controller for a quadrotor that lost a propeller.
#[derive(Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a scenario offline over the simulated plant and write its report.
    Sim(app::simulate::SimArgs),
    /// Linear stability of the spinning hover (and a long nonlinear hover) for both laws and pairs.
    Stability(app::study::StabilityArgs),
    /// Sweep the handover envelope: recovery from a tumbling, barely spinning start, and landing.
    Envelope(app::study::EnvelopeArgs),
    /// The main job: SITL and daemon on loopback UDP, hover, motor failure, landing, summary.
    Demo(app::demo::DemoArgs),
    /// The emergency controller daemon on MAVLink over UDP.
    Daemon(app::daemon::DaemonArgs),
    /// The simulated vehicle on MAVLink over UDP.
    Sitl(app::sitl::SitlArgs),
    /// Monte Carlo over sampled failures on the realistic plant (`merge` joins shard outputs).
    Campaign(app::campaign::CampaignArgs),
    /// Draw a tlog (the daemon's, the SITL's or a ground station's) as the simulator's figures.
    Plot(app::plot::PlotArgs),
    /// The effective configuration (`show [NAME]`) and the built-in files (`list`).
    Config(app::config_cmd::ConfigArgs),
    /// A vehicle file's rotors: numbers, output channels, spin; `--plot` draws it from above.
    Vehicle(app::vehicle_cmd::VehicleArgs),
}

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    let result = match Cli::parse().command {
        Command::Sim(a) => app::simulate::main(a),
        Command::Stability(a) => app::study::stability_main(a),
        Command::Envelope(a) => app::study::envelope_main(a),
        Command::Sitl(a) => app::sitl::main(a),
        Command::Daemon(a) => app::daemon::main(a),
        Command::Demo(a) => app::demo::main(a),
        Command::Campaign(a) => app::campaign::main(a),
        Command::Config(a) => app::config_cmd::main(a),
        Command::Plot(a) => app::plot::main(a),
        Command::Vehicle(a) => app::vehicle_cmd::main(a),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::from(exit_status(&e))
        }
    }
}

/// 2 for usage and configuration errors (as clap uses for its own), 1 for runtime failures.
fn exit_status(e: &anyhow::Error) -> u8 {
    let usage = e.chain().any(|c| {
        c.is::<birotor::config::ConfigError>()
            || c.is::<birotor::link::signing::KeyError>()
            || c.is::<birotor::link::EndpointError>()
    });
    if usage {
        2
    } else {
        1
    }
}
