//! The `stprim` command.

fn main() {
    // The handles, not their locks: a lock held for the whole run would
    // block any other thread's `eprintln!` (an experiment's workers, say)
    // while the main thread waits for that thread, for ever. Each write
    // takes the lock for itself.
    let code = stprim::cli::run(
        std::env::args_os(),
        &mut std::io::stdout(),
        &mut std::io::stderr(),
    );
    std::process::exit(code);
}
