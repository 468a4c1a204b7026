use std::process::ExitCode;

fn main() -> ExitCode {
    haulm::cli::main()
}
