//! One module per subcommand: each has `Args` (clap) and `run(Args)`.

pub mod codec;
pub mod dump;
pub mod network;
pub mod run;
pub mod send;
