//! The `skyframe` command: parses the command line, wires the crates together,
//! and turns their typed errors into one-line reasons. It holds no algorithm.

mod cli;

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(
    name = "skyframe",
    version,
    about = "An autonomous indoor photographer for the Parrot Bebop 2"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Score the composition of a set of detection boxes (or a photo) against a reference.
    Score(cli::score::ScoreArgs),
    /// Write a reference composition from a photo you like (its people's mixture).
    Reference(cli::reference::ReferenceArgs),
    /// Run the viewpoint search as an ask/tell process over JSON lines on stdin/stdout.
    Plan(cli::plan::PlanArgs),
    /// Run the real-time daemon: fly the configured backend over iceoryx2, record to MCAP.
    Run(cli::run::RunArgs),
    /// Re-run the loop on a recording; with --check, fail unless every output matches bit for bit.
    Replay(cli::replay::ReplayArgs),
    /// Fly a simulated photo mission (or compare the planners over many seeds).
    Sim(cli::sim::SimArgs),
    /// Emulate a Bebop 2 (its real protocol and video) flying the simulator, with fault injection.
    Emulate(cli::emulate::EmulateArgs),
    /// Camera pose from the ArUco marker at the world origin, for each image.
    Locate(cli::locate::LocateArgs),
    /// Write the world-origin ArUco marker as a sheet to print at true scale.
    Marker(cli::marker::MarkerArgs),
    /// Run the perception or slam-lite node as its own process on the daemon's bus.
    Node(cli::node::NodeArgs),
    /// Download the photos on the configured drone that the local photos folder lacks.
    FetchPhotos(cli::fetch_photos::FetchPhotosArgs),
}

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Score(args) => cli::score::run(args),
        Command::Reference(args) => cli::reference::run(args),
        Command::Plan(args) => cli::plan::run(args),
        Command::Run(args) => cli::run::run(args),
        Command::Replay(args) => cli::replay::run(args),
        Command::Sim(args) => cli::sim::run(args),
        Command::Emulate(args) => cli::emulate::run(args),
        Command::Locate(args) => cli::locate::run(args),
        Command::Marker(args) => cli::marker::run(args),
        Command::Node(args) => cli::node::run(args),
        Command::FetchPhotos(args) => cli::fetch_photos::run(args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(error) => {
            // One line: the outermost context first, then its causes.
            eprintln!("skyframe: {error:#}");
            if error.downcast_ref::<cli::run::NoPhoto>().is_some() {
                std::process::ExitCode::from(cli::run::NoPhoto::EXIT_CODE)
            } else {
                std::process::ExitCode::FAILURE
            }
        }
    }
}
