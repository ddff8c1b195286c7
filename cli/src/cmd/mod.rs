//! One module per subcommand: each has `Args` (clap) and `run(Args)`.

pub mod codec;
pub mod compare;
pub mod cycles;
pub mod dump;
pub mod fmu;
pub mod network;
pub mod replay;
pub mod run;
pub mod scenarios;
pub mod send;
pub mod sweep;
pub mod tickprobe;
pub mod validate;
