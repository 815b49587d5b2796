use clap::{Parser, Subcommand};
use common::cli::CommonArgs;

const EXAMPLES: &str = "\
Examples:
  edge model --q 0,0.5,0,-1.2,0,0.8,0 --json
  edge model --q 0,0,0,0,0,0,0 --tcp flange";

/// The edge computer beside the robot: FRI client, self-tuning impedance, FSM.
#[derive(Debug, Parser)]
#[command(name = "edge", version, after_help = EXAMPLES)]
struct Cli {
    #[command(flatten)]
    common: CommonArgs,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Evaluate the robot model at one configuration (check a URDF, script tests).
    Model(edge::inspect::ModelArgs),
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Model(args) => edge::inspect::run(&cli.common, &args),
    }
}
