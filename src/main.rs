//! `askact`: one binary whose subcommands are the process roles and the tools.

use clap::Parser;

mod cli;
mod config;
mod eval;
mod run_config;
mod supervise;

fn main() -> std::process::ExitCode {
    render::prefer_single_threaded_lavapipe();
    let args = cli::Cli::parse();
    cli::init_tracing(args.verbose);
    match cli::dispatch(args.command) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {}", cli::error_report(&err));
            std::process::ExitCode::FAILURE
        }
    }
}
