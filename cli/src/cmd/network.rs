//! `evsil network`: the DBC as a table, with the bus load it makes.

use evsil_dbc::msg::MESSAGES;
use evsil_dbc::network::bus_load;
use std::process::ExitCode;

/// Arguments of `evsil network`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Bit rate for the bus-load figures, bit/s (at least 1).
    #[arg(long, default_value_t = 500_000, value_parser = clap::value_parser!(u32).range(1..))]
    bitrate: u32,
    /// Also list every signal.
    #[arg(long, short)]
    signals: bool,
}

/// Bus-load budget of the design.
const LOAD_BUDGET: f64 = 0.30;

/// Prints the network table.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let (rows, total) = bus_load(args.bitrate);
    println!("evsil network (dbc/evsil.dbc), {} messages", MESSAGES.len());
    println!();
    println!(
        "{:<6} {:<17} {:>3} {:<6} {:>7} {:>4} {:>9} {:>7}",
        "ID", "message", "DLC", "sender", "cycle", "E2E", "bits(wc)", "load"
    );
    for def in MESSAGES {
        let row = rows.iter().find(|r| r.def.id == def.id);
        let cycle = def.cycle_time_ms.map(|c| format!("{c} ms")).unwrap_or_else(|| "event".into());
        let (bits, load) = match row {
            Some(r) => (r.bits.to_string(), format!("{:.2} %", r.load * 100.0)),
            None => ("-".into(), "-".into()),
        };
        println!(
            "0x{:<4X} {:<17} {:>3} {:<6} {:>7} {:>4} {:>9} {:>7}",
            def.id.raw(),
            def.name,
            def.dlc,
            def.transmitter,
            cycle,
            if def.e2e.is_some() { "yes" } else { "-" },
            bits,
            load
        );
        if args.signals {
            for s in def.signals {
                println!(
                    "         {:<24} {:>2}|{:<2} x{} {:+} [{}, {}] {}",
                    s.name, s.start_bit, s.size, s.factor, s.offset, s.min, s.max, s.unit
                );
            }
        }
    }
    let production: f64 = rows.iter().filter(|r| !r.def.name.starts_with("SIL_")).map(|r| r.load).sum();
    println!();
    println!(
        "bus load at {} kbit/s, worst-case bit stuffing: {:.1} % in all ({:.1} % vehicle frames, {:.1} % bench-only SIL_ frames); budget {:.0} %",
        args.bitrate / 1000,
        total * 100.0,
        production * 100.0,
        (total - production) * 100.0,
        LOAD_BUDGET * 100.0
    );
    if total > LOAD_BUDGET {
        eprintln!("warning: the network exceeds its bus-load budget");
        return Ok(ExitCode::from(1));
    }
    Ok(ExitCode::SUCCESS)
}
