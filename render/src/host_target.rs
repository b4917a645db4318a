//! Colour targets the CPU reads in place, for lavapipe ([`RgbPack::Direct`]).
//!
//! On lavapipe device memory is host memory and every image is stored row-major, so a
//! LINEAR-tiled colour image bound to host-visible, coherent memory can be mapped once and read
//! as soon as the frame's submission has finished. The pack into the caller's slice is then the
//! only copy of a frame: the texture → staging-buffer copy of [`RgbPack::Cpu`] goes away.
//!
//! wgpu cannot allocate such an image, so it is made with raw Vulkan (`ash`, the version
//! wgpu-hal uses) and handed to wgpu as an externally owned texture. Two things lie outside
//! Vulkan's rules and hold on lavapipe alone: host reads of a linear image are defined only in
//! the GENERAL layout (wgpu keeps it in COLOR_ATTACHMENT_OPTIMAL; lavapipe has one layout for
//! all), and they need a host-read memory dependency after the submission (wgpu records none;
//! lavapipe's fence wait already orders its CPU writes before our reads). So the renderer offers
//! this path on lavapipe only, and a test checks its frames equal the copy path's byte for byte.
//!
//! [`RgbPack::Direct`]: crate::RgbPack::Direct
//! [`RgbPack::Cpu`]: crate::RgbPack::Cpu

use std::sync::Arc;

use ash::vk;

/// The colour layers' format (RGBA, packed to RGB on readback).
pub(crate) const COLOUR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;

/// Why a mapped colour target could not be made.
#[derive(Debug, thiserror::Error)]
#[error("mapped render target (rgb_pack = \"direct\"): {0}")]
pub struct HostTargetError(String);

/// The mapped memory behind one image. Shared by the layer (which reads it) and the image's drop
/// callback, so it is freed only when both are gone: wgpu may destroy the image first (on
/// device loss), and the layer's pointer must stay valid until the layer itself is dropped.
struct HostMemory {
    device: ash::Device,
    memory: vk::DeviceMemory,
}

impl Drop for HostMemory {
    fn drop(&mut self) {
        // SAFETY: the memory was allocated on `device`, which is alive: every holder of this
        // value also keeps wgpu's device alive (the layer through its texture, the drop callback
        // because wgpu runs it while the texture still holds the device). Freeing also unmaps.
        unsafe { self.device.free_memory(self.memory, None) };
    }
}

/// One env's colour target, mapped for the renderer's lifetime.
pub(crate) struct HostLayer {
    pub view: wgpu::TextureView,
    /// Declared before `_texture`, so it is released while the texture still holds the device.
    memory: Arc<HostMemory>,
    _texture: wgpu::Texture,
    /// First byte of the image's pixels in the mapping.
    ptr: *const u8,
    len: usize,
    /// Bytes from one row to the next (at least width × 4).
    pub row_pitch: usize,
}

// SAFETY: `ptr` points into `memory`, which this layer keeps mapped and allocated; it is plain
// host memory that any thread may read, and the renderer reads it only after the frame's
// submission has completed.
unsafe impl Send for HostLayer {}
// SAFETY: as above; `bytes` only reads.
unsafe impl Sync for HostLayer {}

impl HostLayer {
    /// The frame's rows, `row_pitch` apart. Valid to read once the submission that drew into
    /// this layer has completed (the renderer polls for that before reading).
    pub fn bytes(&self) -> &[u8] {
        let _owner = &self.memory;
        // SAFETY: `ptr..ptr + len` lies inside the mapped allocation (checked against the
        // image's subresource layout at creation), which `memory` keeps mapped.
        unsafe { std::slice::from_raw_parts(self.ptr, self.len) }
    }
}

/// Whether this adapter is lavapipe on Vulkan, the only driver [`create_layer`] is for
/// (llvmpipe through GL is the same rasteriser, but wgpu's GL images are not Vulkan images).
pub(crate) fn is_lavapipe(info: &wgpu::AdapterInfo) -> bool {
    is_lavapipe_adapter(info.backend, info.device_type, &info.name)
}

fn is_lavapipe_adapter(backend: wgpu::Backend, device_type: wgpu::DeviceType, name: &str) -> bool {
    backend == wgpu::Backend::Vulkan
        && device_type == wgpu::DeviceType::Cpu
        && name.starts_with("llvmpipe")
}

/// A `width` × `height` RGBA8 colour target in mapped host memory.
pub(crate) fn create_layer(
    device: &wgpu::Device,
    width: u32,
    height: u32,
    label: &str,
) -> Result<HostLayer, HostTargetError> {
    let fail = |what: &str| HostTargetError(what.to_string());
    // SAFETY: `hal` borrows wgpu's device, so the raw device and instance are alive here.
    let hal = unsafe { device.as_hal::<wgpu::hal::api::Vulkan>() }
        .ok_or_else(|| fail("the device is not a Vulkan device"))?;
    let raw = hal.raw_device().clone();
    let instance = hal.shared_instance().raw_instance();
    let physical = hal.raw_physical_device();
    let format = vk::Format::R8G8B8A8_UNORM;
    let usage = vk::ImageUsageFlags::COLOR_ATTACHMENT;
    // SAFETY: plain queries on a live physical device.
    let supported = unsafe {
        instance
            .get_physical_device_format_properties(physical, format)
            .linear_tiling_features
            .contains(vk::FormatFeatureFlags::COLOR_ATTACHMENT)
            && instance
                .get_physical_device_image_format_properties(
                    physical,
                    format,
                    vk::ImageType::TYPE_2D,
                    vk::ImageTiling::LINEAR,
                    usage,
                    vk::ImageCreateFlags::empty(),
                )
                .is_ok_and(|p| p.max_extent.width >= width && p.max_extent.height >= height)
    };
    if !supported {
        return Err(fail(&format!(
            "a linear {width}x{height} RGBA8 image cannot be a colour attachment here"
        )));
    }
    let info = vk::ImageCreateInfo::default()
        .image_type(vk::ImageType::TYPE_2D)
        .format(format)
        .extent(vk::Extent3D {
            width,
            height,
            depth: 1,
        })
        .mip_levels(1)
        .array_layers(1)
        .samples(vk::SampleCountFlags::TYPE_1)
        .tiling(vk::ImageTiling::LINEAR)
        .usage(usage)
        .sharing_mode(vk::SharingMode::EXCLUSIVE)
        .initial_layout(vk::ImageLayout::UNDEFINED);
    // SAFETY: a valid create info on a live device; the image is destroyed on every error path
    // below, or by wgpu's drop callback once handed over.
    let image = unsafe { raw.create_image(&info, None) }
        .map_err(|e| fail(&format!("vkCreateImage: {e}")))?;
    let destroy_image = |raw: &ash::Device| {
        // SAFETY: `image` was made on `raw` and is not in use (not yet handed to wgpu).
        unsafe { raw.destroy_image(image, None) }
    };
    // SAFETY: queries on live objects.
    let (requirements, memory_types) = unsafe {
        (
            raw.get_image_memory_requirements(image),
            instance.get_physical_device_memory_properties(physical),
        )
    };
    let wanted = vk::MemoryPropertyFlags::HOST_VISIBLE | vk::MemoryPropertyFlags::HOST_COHERENT;
    let Some(type_index) = memory_types
        .memory_types_as_slice()
        .iter()
        .enumerate()
        .position(|(i, t)| {
            requirements.memory_type_bits & (1 << i) != 0 && t.property_flags.contains(wanted)
        })
    else {
        destroy_image(&raw);
        return Err(fail(
            "no host-visible coherent memory type for a linear image",
        ));
    };
    let alloc = vk::MemoryAllocateInfo::default()
        .allocation_size(requirements.size)
        .memory_type_index(type_index as u32);
    // SAFETY: a valid allocate info on a live device.
    let memory = match unsafe { raw.allocate_memory(&alloc, None) } {
        Ok(memory) => Arc::new(HostMemory {
            device: raw.clone(),
            memory,
        }),
        Err(e) => {
            destroy_image(&raw);
            return Err(fail(&format!("vkAllocateMemory: {e}")));
        }
    };
    // SAFETY: image and memory are fresh, the type fits the requirements, offset 0 is aligned.
    // On the error paths `memory` frees the allocation when it drops.
    let mapped = unsafe {
        raw.bind_image_memory(image, memory.memory, 0)
            .and_then(|()| {
                raw.map_memory(
                    memory.memory,
                    0,
                    vk::WHOLE_SIZE,
                    vk::MemoryMapFlags::empty(),
                )
            })
            .map(|p| {
                (
                    p.cast::<u8>().cast_const(),
                    raw.get_image_subresource_layout(
                        image,
                        vk::ImageSubresource {
                            aspect_mask: vk::ImageAspectFlags::COLOR,
                            mip_level: 0,
                            array_layer: 0,
                        },
                    ),
                )
            })
    };
    let (base, layout) = match mapped {
        Ok(m) => m,
        Err(e) => {
            destroy_image(&raw);
            return Err(fail(&format!("binding or mapping the image memory: {e}")));
        }
    };
    let row_pitch = layout.row_pitch as usize;
    let len = row_pitch * height as usize;
    if row_pitch < width as usize * 4
        || (layout.size as usize) < len
        || layout.offset + len as u64 > requirements.size
    {
        destroy_image(&raw);
        return Err(fail(&format!(
            "unexpected linear layout: row pitch {row_pitch}, size {}",
            layout.size
        )));
    }
    let size = wgpu::Extent3d {
        width,
        height,
        depth_or_array_layers: 1,
    };
    let hal_desc = wgpu::hal::TextureDescriptor {
        label: Some(label),
        size,
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format: COLOUR_FORMAT,
        usage: wgpu::TextureUses::COLOR_TARGET,
        memory_flags: wgpu::hal::MemoryFlags::empty(),
        view_formats: Vec::new(),
    };
    // wgpu calls this when it destroys the image (texture dropped, or device lost); the memory
    // goes once the layer has let go of it too.
    let owner = Arc::clone(&memory);
    let on_drop: wgpu::hal::DropCallback = Box::new(move || {
        // SAFETY: wgpu is done with the image; `owner` keeps its device alive (see HostMemory).
        unsafe { owner.device.destroy_image(image, None) };
        drop(owner);
    });
    // SAFETY: `image` is a valid 2D colour image matching `hal_desc`; wgpu owns it from here.
    let hal_texture = unsafe {
        hal.texture_from_raw(
            image,
            &hal_desc,
            Some(on_drop),
            wgpu::hal::vulkan::TextureMemory::External,
        )
    };
    drop(hal);
    // SAFETY: `hal_texture` came from this device and matches the descriptor.
    let texture = unsafe {
        device.create_texture_from_hal::<wgpu::hal::api::Vulkan>(
            hal_texture,
            &wgpu::TextureDescriptor {
                label: Some(label),
                size,
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format: COLOUR_FORMAT,
                usage: wgpu::TextureUsages::RENDER_ATTACHMENT,
                view_formats: &[],
            },
            wgpu::TextureUses::UNINITIALIZED,
        )
    };
    let view = texture.create_view(&Default::default());
    Ok(HostLayer {
        view,
        memory,
        _texture: texture,
        // SAFETY: `layout.offset + len` lies within the mapped allocation (checked above).
        ptr: unsafe { base.add(layout.offset as usize) },
        len,
        row_pitch,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_lavapipe_on_vulkan_reads_in_place() {
        let llvmpipe = "llvmpipe (LLVM 15.0.6, 256 bits)";
        let cpu = wgpu::DeviceType::Cpu;
        assert!(is_lavapipe_adapter(wgpu::Backend::Vulkan, cpu, llvmpipe));
        assert!(!is_lavapipe_adapter(wgpu::Backend::Gl, cpu, llvmpipe));
        assert!(!is_lavapipe_adapter(
            wgpu::Backend::Vulkan,
            cpu,
            "SwiftShader Device"
        ));
        let gpu = wgpu::DeviceType::DiscreteGpu;
        assert!(!is_lavapipe_adapter(
            wgpu::Backend::Vulkan,
            gpu,
            "NVIDIA H100 80GB HBM3"
        ));
    }
}
