//! Renderer settings: resolution, field of view, backend, batching and the Set-of-Marks switch.

use serde::{Deserialize, Serialize};

/// Which wgpu backend to open.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BackendChoice {
    /// `WGPU_BACKEND` if set, else Vulkan (lavapipe on CPU machines), else GL.
    #[default]
    Auto,
    Vulkan,
    Gl,
}

/// Where RGBA render targets become the tight RGB rows callers receive.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RgbPack {
    /// `Direct` on lavapipe (`Cpu` on another CPU adapter), `Gpu` on a real GPU: on lavapipe
    /// the "device" is the CPU too, and its compute path measured slower than the SIMD pack.
    #[default]
    Auto,
    /// lavapipe only: the CPU packs straight from the mapped render target into the caller's
    /// slice, one copy a frame (see `host_target.rs`).
    Direct,
    /// A compute pass packs RGBA to tight RGB on the device; the CPU does one `memcpy` per
    /// frame from the mapped buffer into the caller's slice.
    Gpu,
    /// The texture is copied to a padded RGBA buffer and the CPU packs it to RGB (SSSE3
    /// shuffles where available) while copying into the caller's slice.
    Cpu,
    /// As `Cpu` with the earlier portable word loop: the bench's baseline.
    CpuScalar,
}

impl RgbPack {
    /// What `Auto` means on an adapter of this type.
    pub fn resolve(self, device_type: wgpu::DeviceType) -> RgbPack {
        match (self, device_type) {
            (RgbPack::Auto, wgpu::DeviceType::Cpu) => RgbPack::Direct,
            (RgbPack::Auto, _) => RgbPack::Gpu,
            (other, _) => other,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            RgbPack::Auto => "auto",
            RgbPack::Direct => "direct",
            RgbPack::Gpu => "gpu",
            RgbPack::Cpu => "cpu",
            RgbPack::CpuScalar => "cpu_scalar",
        }
    }
}

impl std::str::FromStr for RgbPack {
    type Err = String;

    fn from_str(text: &str) -> Result<RgbPack, String> {
        [
            RgbPack::Auto,
            RgbPack::Direct,
            RgbPack::Gpu,
            RgbPack::Cpu,
            RgbPack::CpuScalar,
        ]
        .into_iter()
        .find(|p| p.name() == text)
        .ok_or_else(|| {
            format!("unknown rgb_pack {text:?}; choose auto, direct, gpu, cpu or cpu_scalar")
        })
    }
}

/// Named resolutions (height × width, as the paper writes 480 × 640).
pub const PRESETS: [(&str, u32, u32); 3] = [
    ("128x128", 128, 128),
    ("224x224", 224, 224),
    ("480x640", 480, 640),
];

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RenderConfig {
    pub width: u32,
    pub height: u32,
    /// Horizontal field of view, degrees.
    pub hfov_deg: f32,
    pub near_m: f32,
    pub far_m: f32,
    pub backend: BackendChoice,
    /// Envs drawn in one pass, copied and mapped together (also capped by device limits).
    pub max_envs_per_pass: u32,
    /// Draw numbered marks on visible objects (the GPT-4o + SoM baseline). Off for training.
    pub set_of_marks: bool,
    /// Where RGBA→RGB packing happens (see [`RgbPack`]).
    pub rgb_pack: RgbPack,
    /// Objects' curved parts whose projected radius is under this many pixels are drawn with
    /// the coarse meshes ([`crate::meshes::COARSE_SEGMENTS`]): their facets then stray from
    /// the true outline by under a pixel, and lavapipe sets up a third of the triangles.
    /// 0 draws every part in full detail.
    pub lod_px: f32,
    /// Draw meshes whose triangles each have one normal (boxes) with flat interpolation: the
    /// same pixels, and lavapipe skips interpolating their colour per pixel. `false` only
    /// for the bench's baseline.
    pub flat_faceted: bool,
}

impl Default for RenderConfig {
    /// 128×128 at 90°: the cheap CPU-training preset.
    fn default() -> RenderConfig {
        RenderConfig {
            width: 128,
            height: 128,
            hfov_deg: 90.0,
            near_m: 0.05,
            far_m: 40.0,
            backend: BackendChoice::Auto,
            max_envs_per_pass: 32,
            set_of_marks: false,
            rgb_pack: RgbPack::Auto,
            lod_px: 7.5,
            flat_faceted: true,
        }
    }
}

#[derive(Debug, thiserror::Error)]
#[error("unknown resolution preset {name:?}; choose one of 128x128, 224x224, 480x640 (H x W)")]
pub struct UnknownPreset {
    pub name: String,
}

impl RenderConfig {
    /// The default config at a named resolution ("128x128", "224x224", "480x640").
    pub fn preset(name: &str) -> Result<RenderConfig, UnknownPreset> {
        let (_, height, width) =
            PRESETS
                .iter()
                .find(|(n, _, _)| *n == name)
                .ok_or_else(|| UnknownPreset {
                    name: name.to_string(),
                })?;
        Ok(RenderConfig {
            width: *width,
            height: *height,
            ..RenderConfig::default()
        })
    }

    pub fn with_resolution(mut self, height: u32, width: u32) -> RenderConfig {
        self.height = height;
        self.width = width;
        self
    }

    pub(crate) fn validate(&self) -> Result<(), String> {
        if self.width == 0 || self.height == 0 {
            return Err(format!(
                "resolution {}x{} (W x H) must be at least 1x1",
                self.width, self.height
            ));
        }
        if !(self.hfov_deg > 1.0 && self.hfov_deg < 179.0) {
            return Err(format!(
                "hfov_deg {} must lie in (1, 179) degrees",
                self.hfov_deg
            ));
        }
        if !(self.lod_px >= 0.0 && self.lod_px.is_finite()) {
            return Err(format!(
                "lod_px {} must be a finite number of pixels >= 0 (0 turns coarse meshes off)",
                self.lod_px
            ));
        }
        if !(self.near_m > 0.0 && self.far_m > self.near_m) {
            return Err(format!(
                "near_m {} and far_m {} must satisfy 0 < near_m < far_m",
                self.near_m, self.far_m
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_resolve_and_unknown_is_named() {
        let paper = RenderConfig::preset("480x640").unwrap();
        assert_eq!((paper.height, paper.width), (480, 640));
        let err = RenderConfig::preset("99x99").unwrap_err();
        assert!(err.to_string().contains("99x99"));
    }

    #[test]
    fn auto_pack_is_direct_on_lavapipe_and_gpu_elsewhere() {
        assert_eq!(
            RgbPack::Auto.resolve(wgpu::DeviceType::Cpu),
            RgbPack::Direct
        );
        assert_eq!(
            RgbPack::Auto.resolve(wgpu::DeviceType::DiscreteGpu),
            RgbPack::Gpu
        );
        assert_eq!(
            RgbPack::CpuScalar.resolve(wgpu::DeviceType::DiscreteGpu),
            RgbPack::CpuScalar
        );
        assert_eq!("cpu_scalar".parse::<RgbPack>(), Ok(RgbPack::CpuScalar));
        assert!("simd".parse::<RgbPack>().unwrap_err().contains("simd"));
        let cfg: RenderConfig = serde_json::from_str(r#"{"rgb_pack": "gpu"}"#).unwrap();
        assert_eq!(cfg.rgb_pack, RgbPack::Gpu);
    }

    #[test]
    fn negative_lod_is_refused() {
        let cfg = RenderConfig {
            lod_px: -1.0,
            ..RenderConfig::default()
        };
        assert!(cfg.validate().unwrap_err().contains("lod_px"));
    }

    #[test]
    fn bad_fov_is_refused() {
        let cfg = RenderConfig {
            hfov_deg: 0.0,
            ..RenderConfig::default()
        };
        assert!(cfg.validate().unwrap_err().contains("hfov_deg"));
    }
}
