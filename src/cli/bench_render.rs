//! `askact bench-render`: renderer frames/s per core and CPU-ms per frame, single and batched,
//! with the readback share measured against a draw-only baseline in the same run, and the
//! readback path's speed against a baseline path (the earlier renderer by default).

use anyhow::Context;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Resolutions as HxW; repeat or comma-separate.
    #[arg(long, value_delimiter = ',', default_values_t = ["224x224".to_string(), "480x640".to_string()])]
    pub resolution: Vec<String>,
    /// Envs per batched call.
    #[arg(long, default_value_t = 16)]
    pub batch: u32,
    /// Frames per measured case.
    #[arg(long, default_value_t = 960)]
    pub frames: u32,
    /// Horizontal field of view, degrees.
    #[arg(long, default_value_t = 90.0)]
    pub hfov_deg: f32,
    /// Readback path to measure: auto, direct, gpu, cpu or cpu_scalar.
    #[arg(long, default_value = "auto")]
    pub rgb_pack: render::RgbPack,
    /// Coarse meshes for parts under this projected radius in pixels (0: full detail).
    #[arg(long, default_value_t = render::RenderConfig::default().lod_px)]
    pub lod_px: f32,
    /// Path measured alongside in the same rounds, reported as a ratio: PACK/LOD_PX[/smooth]
    /// ("smooth": interpolated shading on boxes too), e.g. cpu/0/smooth (the default: the
    /// earlier renderer), cpu/7.5 (readback through a copy, all else as now) or auto/7.5/smooth
    /// (flat shading alone); "none" skips it.
    #[arg(long, default_value = "cpu/0/smooth")]
    pub baseline: String,
    /// Also write the report as JSON to this file.
    #[arg(long)]
    pub json: Option<std::path::PathBuf>,
}

fn parse_resolution(text: &str) -> anyhow::Result<(u32, u32)> {
    let (h, w) = text
        .split_once('x')
        .with_context(|| format!("resolution {text:?} is not HxW, e.g. 224x224 or 480x640"))?;
    let h = h
        .trim()
        .parse()
        .with_context(|| format!("height in {text:?}"))?;
    let w = w
        .trim()
        .parse()
        .with_context(|| format!("width in {text:?}"))?;
    Ok((h, w))
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let resolutions = args
        .resolution
        .iter()
        .map(|r| parse_resolution(r))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let baseline = match args.baseline.as_str() {
        "none" => None,
        other => {
            let mut parts = other.split('/');
            let (Some(pack), Some(lod), shading, None) =
                (parts.next(), parts.next(), parts.next(), parts.next())
            else {
                anyhow::bail!(
                    "--baseline {other:?} is not PACK/LOD_PX[/smooth], e.g. cpu/0/smooth"
                );
            };
            let flat_faceted = match shading {
                None => true,
                Some("smooth") => false,
                Some(x) => anyhow::bail!("--baseline: {x:?} is not \"smooth\""),
            };
            Some(render::bench::BaselinePath {
                flat_faceted,
                rgb_pack: pack
                    .parse()
                    .map_err(anyhow::Error::msg)
                    .context("--baseline")?,
                lod_px: lod
                    .parse()
                    .with_context(|| format!("--baseline: lod_px {lod:?} is not a number"))?,
            })
        }
    };
    let cfg = render::bench::BenchConfig {
        resolutions,
        batch_envs: args.batch,
        frames: args.frames,
        hfov_deg: args.hfov_deg,
        rgb_pack: args.rgb_pack,
        lod_px: args.lod_px,
        baseline,
        ..Default::default()
    };
    let report = render::bench::run(&cfg).context("render benchmark")?;
    print!("{}", report.table());
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&report)?;
        std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
