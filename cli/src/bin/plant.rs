//! The `plant` process: the tick master of a multi-process run
//! (`runtime::plant`). Started by `orchestrator up`.

fn main() -> std::process::ExitCode {
    runtime::plant::main()
}
