//! The render bench without linking the whole `askact` binary:
//! `cargo run -p render --example bench_render [-- FILE.json]`.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let report = render::bench::run(&render::bench::BenchConfig::default())?;
    print!("{}", report.table());
    if let Some(path) = std::env::args().nth(1) {
        std::fs::write(path, serde_json::to_string_pretty(&report)?)?;
    }
    Ok(())
}
