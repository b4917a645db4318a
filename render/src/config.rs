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
    fn bad_fov_is_refused() {
        let cfg = RenderConfig {
            hfov_deg: 0.0,
            ..RenderConfig::default()
        };
        assert!(cfg.validate().unwrap_err().contains("hfov_deg"));
    }
}
