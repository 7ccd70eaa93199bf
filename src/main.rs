//! The `checkup` command line: a thin layer over the `checkup` library.

mod cli;

fn main() -> std::process::ExitCode {
    cli::main()
}
