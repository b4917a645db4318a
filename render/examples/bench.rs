//! The render bench without the `askact` binary: `cargo run -p render --example bench [frames]`.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let frames = std::env::args()
        .nth(1)
        .map(|f| f.parse())
        .transpose()?
        .unwrap_or(960);
    let cfg = render::bench::BenchConfig {
        frames,
        ..Default::default()
    };
    print!("{}", render::bench::run(&cfg)?.table());
    Ok(())
}
