//! Colour targets the CPU reads in place, for lavapipe ([`RgbPack::Direct`]).
//!
//! On lavapipe device memory is host memory and every image is stored row-major, so a
//! LINEAR-tiled colour image bound to host-visible, coherent memory can be mapped once and read
//! as soon as the frame's submission has finished. The pack into the caller's slice is then the
//! only copy of a frame: the texture → staging-buffer copy of [`RgbPack::Cpu`] goes away.
//!
//! wgpu cannot allocate such an image, so it is made with raw Vulkan (`ash`, the version
//! wgpu-hal uses) and handed to wgpu as an externally owned texture whose drop callback frees
//! it. Vulkan defines host reads of a linear image only in the GENERAL layout, while wgpu keeps
//! it in COLOR_ATTACHMENT_OPTIMAL; lavapipe has one layout for all of them. So the renderer offers
//! this path on lavapipe alone, and a test checks its frames equal the copy path's byte for byte.
//!
//! [`RgbPack::Direct`]: crate::RgbPack::Direct
//! [`RgbPack::Cpu`]: crate::RgbPack::Cpu

use ash::vk;

use crate::renderer::COLOUR_FORMAT;

/// One env's colour target, mapped for the renderer's lifetime.
pub(crate) struct HostLayer {
    /// Owns the image and its memory (freed by the drop callback once wgpu is done with it).
    _texture: wgpu::Texture,
    pub view: wgpu::TextureView,
    /// First byte of the image's pixels in the mapping.
    ptr: *const u8,
    len: usize,
    /// Bytes from one row to the next (at least width × 4).
    pub row_pitch: usize,
}

// SAFETY: `ptr` points into memory that `_texture` owns and frees only after the texture is
// dropped, which cannot happen while the layer exists; the memory is plain host memory that any
// thread may read, and the renderer reads it only after the frame's submission has completed.
unsafe impl Send for HostLayer {}
// SAFETY: as above; `bytes` only reads.
unsafe impl Sync for HostLayer {}

impl HostLayer {
    /// The frame's rows, `row_pitch` apart. Valid to read once the submission that drew into
    /// this layer has completed (the renderer polls for that before reading).
    pub fn bytes(&self) -> &[u8] {
        // SAFETY: `ptr..ptr + len` lies inside the mapped memory (checked against the image's
        // subresource layout at creation), which stays mapped while `_texture` lives.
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

/// A `width` × `height` RGBA8 colour target in mapped host memory, or why not.
pub(crate) fn create_layer(
    device: &wgpu::Device,
    width: u32,
    height: u32,
    label: &str,
) -> Result<HostLayer, String> {
    // SAFETY: the raw handles are used while `hal` (and so the device) is alive; every object
    // made here is either handed to wgpu (which then owns it) or destroyed on the error paths.
    unsafe {
        let hal = device
            .as_hal::<wgpu::hal::api::Vulkan>()
            .ok_or("the device is not a Vulkan device")?;
        let raw = hal.raw_device().clone();
        let instance = hal.shared_instance().raw_instance();
        let physical = hal.raw_physical_device();
        let format = vk::Format::R8G8B8A8_UNORM;
        let features = instance
            .get_physical_device_format_properties(physical, format)
            .linear_tiling_features;
        if !features.contains(vk::FormatFeatureFlags::COLOR_ATTACHMENT) {
            return Err("linear RGBA8 images cannot be colour attachments here".into());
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
            .usage(vk::ImageUsageFlags::COLOR_ATTACHMENT | vk::ImageUsageFlags::TRANSFER_SRC)
            .sharing_mode(vk::SharingMode::EXCLUSIVE)
            .initial_layout(vk::ImageLayout::UNDEFINED);
        let image = raw
            .create_image(&info, None)
            .map_err(|e| format!("vkCreateImage: {e}"))?;
        let requirements = raw.get_image_memory_requirements(image);
        let wanted = vk::MemoryPropertyFlags::HOST_VISIBLE | vk::MemoryPropertyFlags::HOST_COHERENT;
        let memory_types = instance.get_physical_device_memory_properties(physical);
        let Some(type_index) = memory_types
            .memory_types_as_slice()
            .iter()
            .enumerate()
            .position(|(i, t)| {
                requirements.memory_type_bits & (1 << i) != 0 && t.property_flags.contains(wanted)
            })
        else {
            raw.destroy_image(image, None);
            return Err("no host-visible coherent memory type for a linear image".into());
        };
        let alloc = vk::MemoryAllocateInfo::default()
            .allocation_size(requirements.size)
            .memory_type_index(type_index as u32);
        let memory = match raw.allocate_memory(&alloc, None) {
            Ok(m) => m,
            Err(e) => {
                raw.destroy_image(image, None);
                return Err(format!("vkAllocateMemory: {e}"));
            }
        };
        let free = move |raw: &ash::Device| {
            raw.destroy_image(image, None);
            raw.free_memory(memory, None);
        };
        if let Err(e) = raw.bind_image_memory(image, memory, 0) {
            free(&raw);
            return Err(format!("vkBindImageMemory: {e}"));
        }
        let base = match raw.map_memory(memory, 0, vk::WHOLE_SIZE, vk::MemoryMapFlags::empty()) {
            Ok(p) => p.cast::<u8>().cast_const(),
            Err(e) => {
                free(&raw);
                return Err(format!("vkMapMemory: {e}"));
            }
        };
        let layout = raw.get_image_subresource_layout(
            image,
            vk::ImageSubresource {
                aspect_mask: vk::ImageAspectFlags::COLOR,
                mip_level: 0,
                array_layer: 0,
            },
        );
        let row_pitch = layout.row_pitch as usize;
        let len = row_pitch * height as usize;
        if row_pitch < width as usize * 4
            || (layout.size as usize) < len
            || layout.offset + len as u64 > requirements.size
        {
            free(&raw);
            return Err(format!(
                "unexpected linear layout: row pitch {row_pitch}, size {}",
                layout.size
            ));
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
            usage: wgpu::TextureUses::COLOR_TARGET | wgpu::TextureUses::COPY_SRC,
            memory_flags: wgpu::hal::MemoryFlags::empty(),
            view_formats: Vec::new(),
        };
        let owner = raw.clone();
        // Freeing the memory also unmaps it.
        let on_drop: wgpu::hal::DropCallback = Box::new(move || free(&owner));
        let hal_texture = hal.texture_from_raw(
            image,
            &hal_desc,
            Some(on_drop),
            wgpu::hal::vulkan::TextureMemory::External,
        );
        drop(hal);
        let texture = device.create_texture_from_hal::<wgpu::hal::api::Vulkan>(
            hal_texture,
            &wgpu::TextureDescriptor {
                label: Some(label),
                size,
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format: COLOUR_FORMAT,
                usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
                view_formats: &[],
            },
            wgpu::TextureUses::UNINITIALIZED,
        );
        let view = texture.create_view(&Default::default());
        Ok(HostLayer {
            _texture: texture,
            view,
            ptr: base.add(layout.offset as usize),
            len,
            row_pitch,
        })
    }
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
