//! The `agent` process: one follower's controller in a multi-process run
//! (`runtime::agent`). Started by `orchestrator up`.

fn main() -> std::process::ExitCode {
    runtime::agent::main()
}
