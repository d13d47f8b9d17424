//! The `bridge` process: the plant host's bridge to the other hosts of a
//! deployment (`bridge::serve`). Started by `orchestrator up --deploy`.

fn main() -> std::process::ExitCode {
    bridge::serve::main()
}
