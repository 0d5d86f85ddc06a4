//! XR_KHR_vulkan_enable and XR_KHR_vulkan_enable2 for the mock runtime, and the swapchain image
//! allocator: real `VkImage`s with bound device memory, created with `ash` on the app's
//! `VkDevice` (the app and the runtime share the process's `libvulkan.so.1`). Images are left in
//! `VK_IMAGE_LAYOUT_UNDEFINED` (the mock has no queue of its own to transition them; lavapipe
//! does not care, hello_xr's render pass starts from UNDEFINED).

use std::collections::HashMap;
use std::ffi::c_char;
use std::sync::OnceLock;

use ash::vk::{self, Handle};
use openxr_sys as xr;
use openxr_sys::Handle as _;

use super::{check_ty, guard, h, input, output, two_call_str, INVALID, OK};
use crate::runtime::{with, ImageAllocator, SwapchainParams, XrResult};

fn entry() -> XrResult<&'static ash::Entry> {
    static ENTRY: OnceLock<Option<ash::Entry>> = OnceLock::new();
    ENTRY
        .get_or_init(|| {
            // SAFETY: loading libvulkan.so.1 runs its initialisers, which is what any Vulkan app
            // does; the app has loaded the same library already.
            unsafe { ash::Entry::load() }.ok()
        })
        .as_ref()
        .ok_or(xr::Result::ERROR_RUNTIME_FAILURE)
}

/// The ash instance table for the app's `VkInstance`.
///
/// # Safety
/// `instance` is a live VkInstance of this process.
unsafe fn instance_table(instance: u64) -> XrResult<ash::Instance> {
    let e = entry()?;
    // SAFETY: forwarded contract.
    Ok(unsafe { ash::Instance::load(e.static_fn(), vk::Instance::from_raw(instance)) })
}

pub(super) unsafe extern "system" fn requirements(
    instance: xr::Instance,
    system: xr::SystemId,
    out: *mut xr::GraphicsRequirementsVulkanKHR,
) -> xr::Result {
    guard("xrGetVulkanGraphicsRequirementsKHR", || {
        // SAFETY: app-provided pointer, NULL-checked.
        let r = unsafe { output(out) }?;
        check_ty(r.ty, xr::StructureType::GRAPHICS_REQUIREMENTS_VULKAN_KHR)?;
        let (min, max) =
            with(|rt| rt.vulkan_requirements(h(instance.into_raw())?, system.into_raw()))?;
        r.min_api_version_supported = min;
        r.max_api_version_supported = max;
        OK
    })
}

pub(super) unsafe extern "system" fn requirements2(
    instance: xr::Instance,
    system: xr::SystemId,
    out: *mut xr::GraphicsRequirementsVulkanKHR,
) -> xr::Result {
    guard("xrGetVulkanGraphicsRequirements2KHR", || {
        // SAFETY: app-provided pointer, NULL-checked.
        let r = unsafe { output(out) }?;
        check_ty(r.ty, xr::StructureType::GRAPHICS_REQUIREMENTS_VULKAN2_KHR)?;
        let (min, max) =
            with(|rt| rt.vulkan_requirements(h(instance.into_raw())?, system.into_raw()))?;
        r.min_api_version_supported = min;
        r.max_api_version_supported = max;
        OK
    })
}

pub(super) unsafe extern "system" fn instance_extensions(
    instance: xr::Instance,
    system: xr::SystemId,
    cap: u32,
    count: *mut u32,
    buf: *mut c_char,
) -> xr::Result {
    guard("xrGetVulkanInstanceExtensionsKHR", || {
        with(|rt| rt.check_system(h(instance.into_raw())?, system.into_raw()))?;
        // The mock needs no Vulkan extension of its own.
        // SAFETY: two-call contract of the caller.
        unsafe { two_call_str("", cap, count, buf) }
    })
}

pub(super) unsafe extern "system" fn device_extensions(
    instance: xr::Instance,
    system: xr::SystemId,
    cap: u32,
    count: *mut u32,
    buf: *mut c_char,
) -> xr::Result {
    guard("xrGetVulkanDeviceExtensionsKHR", || {
        with(|rt| rt.check_system(h(instance.into_raw())?, system.into_raw()))?;
        // SAFETY: two-call contract of the caller.
        unsafe { two_call_str("", cap, count, buf) }
    })
}

/// Picks the physical device on the app's VkInstance: the first one (lavapipe in the tests).
fn pick_physical_device(xr_instance: u64, vk_instance: xr::platform::VkInstance) -> XrResult<u64> {
    if vk_instance.is_null() {
        return Err(INVALID);
    }
    // SAFETY: the app passes its live VkInstance.
    let table = unsafe { instance_table(vk_instance as u64) }?;
    // SAFETY: a valid instance table.
    let devices = unsafe { table.enumerate_physical_devices() }
        .map_err(|_| xr::Result::ERROR_RUNTIME_FAILURE)?;
    let pd = devices.first().ok_or(xr::Result::ERROR_RUNTIME_FAILURE)?.as_raw();
    with(|rt| {
        rt.note_vulkan_physical_device(xr_instance, pd)?;
        rt.note_vulkan_instance(xr_instance, vk_instance as u64)
    })?;
    Ok(pd)
}

pub(super) unsafe extern "system" fn graphics_device(
    instance: xr::Instance,
    system: xr::SystemId,
    vk_instance: xr::platform::VkInstance,
    out: *mut xr::platform::VkPhysicalDevice,
) -> xr::Result {
    guard("xrGetVulkanGraphicsDeviceKHR", || {
        let raw = h(instance.into_raw())?;
        with(|rt| rt.check_system(raw, system.into_raw()))?;
        // SAFETY: app-provided pointer, NULL-checked.
        let out = unsafe { output(out) }?;
        let pd = pick_physical_device(raw, vk_instance)?;
        *out = pd as xr::platform::VkPhysicalDevice;
        OK
    })
}

pub(super) unsafe extern "system" fn graphics_device2(
    instance: xr::Instance,
    info: *const xr::VulkanGraphicsDeviceGetInfoKHR,
    out: *mut xr::platform::VkPhysicalDevice,
) -> xr::Result {
    guard("xrGetVulkanGraphicsDevice2KHR", || {
        let raw = h(instance.into_raw())?;
        // SAFETY: app-provided pointers, NULL-checked.
        let i = unsafe { input(info) }?;
        // SAFETY: as above.
        let out = unsafe { output(out) }?;
        check_ty(i.ty, xr::StructureType::VULKAN_GRAPHICS_DEVICE_GET_INFO_KHR)?;
        with(|rt| rt.check_system(raw, i.system_id.into_raw()))?;
        let pd = pick_physical_device(raw, i.vulkan_instance)?;
        *out = pd as xr::platform::VkPhysicalDevice;
        OK
    })
}

pub(super) unsafe extern "system" fn create_instance(
    instance: xr::Instance,
    info: *const xr::VulkanInstanceCreateInfoKHR,
    out: *mut xr::platform::VkInstance,
    vk_result: *mut xr::platform::VkResult,
) -> xr::Result {
    guard("xrCreateVulkanInstanceKHR", || {
        let raw = h(instance.into_raw())?;
        // SAFETY: app-provided pointers, NULL-checked.
        let i = unsafe { input(info) }?;
        // SAFETY: as above.
        let out = unsafe { output(out) }?;
        // SAFETY: as above.
        let vk_result = unsafe { output(vk_result) }?;
        check_ty(i.ty, xr::StructureType::VULKAN_INSTANCE_CREATE_INFO_KHR)?;
        with(|rt| rt.check_system(raw, i.system_id.into_raw()))?;
        if i.create_flags.into_raw() != 0 || i.vulkan_create_info.is_null() {
            return Err(INVALID);
        }
        let gipa = i.pfn_get_instance_proc_addr.ok_or(INVALID)?;
        // SAFETY: the app's vkGetInstanceProcAddr, asked for a global command.
        let f = unsafe { gipa(std::ptr::null(), c"vkCreateInstance".as_ptr()) }
            .ok_or(xr::Result::ERROR_RUNTIME_FAILURE)?;
        // SAFETY: vkGetInstanceProcAddr returned the function for this name.
        let create: vk::PFN_vkCreateInstance = unsafe { std::mem::transmute(f) };
        let mut vi = vk::Instance::null();
        // SAFETY: the app's create info and allocator, passed through unchanged.
        let r = unsafe {
            create(
                i.vulkan_create_info as *const vk::InstanceCreateInfo,
                i.vulkan_allocator as *const vk::AllocationCallbacks,
                &mut vi,
            )
        };
        *vk_result = r.as_raw();
        if r == vk::Result::SUCCESS {
            *out = vi.as_raw() as xr::platform::VkInstance;
            with(|rt| rt.note_vulkan_instance(raw, vi.as_raw()))?;
            OK
        } else {
            Err(xr::Result::ERROR_RUNTIME_FAILURE)
        }
    })
}

pub(super) unsafe extern "system" fn create_device(
    instance: xr::Instance,
    info: *const xr::VulkanDeviceCreateInfoKHR,
    out: *mut xr::platform::VkDevice,
    vk_result: *mut xr::platform::VkResult,
) -> xr::Result {
    guard("xrCreateVulkanDeviceKHR", || {
        let raw = h(instance.into_raw())?;
        // SAFETY: app-provided pointers, NULL-checked.
        let i = unsafe { input(info) }?;
        // SAFETY: as above.
        let out = unsafe { output(out) }?;
        // SAFETY: as above.
        let vk_result = unsafe { output(vk_result) }?;
        check_ty(i.ty, xr::StructureType::VULKAN_DEVICE_CREATE_INFO_KHR)?;
        with(|rt| rt.check_system(raw, i.system_id.into_raw()))?;
        if i.create_flags.into_raw() != 0 || i.vulkan_create_info.is_null() {
            return Err(INVALID);
        }
        let expected = with(|rt| rt.vulkan_physical_device(raw))?;
        if expected != Some(i.vulkan_physical_device as u64) {
            return Err(INVALID);
        }
        let vi = with(|rt| rt.vulkan_instance(raw))?.ok_or(xr::Result::ERROR_CALL_ORDER_INVALID)?;
        let gipa = i.pfn_get_instance_proc_addr.ok_or(INVALID)?;
        // SAFETY: the app's vkGetInstanceProcAddr with its live instance.
        let f = unsafe { gipa(vi as xr::platform::VkInstance, c"vkCreateDevice".as_ptr()) }
            .ok_or(xr::Result::ERROR_RUNTIME_FAILURE)?;
        // SAFETY: vkGetInstanceProcAddr returned the function for this name.
        let create: vk::PFN_vkCreateDevice = unsafe { std::mem::transmute(f) };
        let mut dev = vk::Device::null();
        // SAFETY: the app's physical device, create info and allocator, passed through.
        let r = unsafe {
            create(
                vk::PhysicalDevice::from_raw(i.vulkan_physical_device as u64),
                i.vulkan_create_info as *const vk::DeviceCreateInfo,
                i.vulkan_allocator as *const vk::AllocationCallbacks,
                &mut dev,
            )
        };
        *vk_result = r.as_raw();
        if r == vk::Result::SUCCESS {
            *out = dev.as_raw() as xr::platform::VkDevice;
            OK
        } else {
            Err(xr::Result::ERROR_RUNTIME_FAILURE)
        }
    })
}

/// Swapchain images on the app's device.
pub(super) struct Allocator {
    device: ash::Device,
    memory_types: vk::PhysicalDeviceMemoryProperties,
    memory: HashMap<u64, vk::DeviceMemory>,
}

impl std::fmt::Debug for Allocator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Allocator")
            .field("device", &self.device.handle())
            .field("images", &self.memory.len())
            .finish()
    }
}

impl Allocator {
    /// Loads the device table from the app's handles (from `XrGraphicsBindingVulkanKHR`).
    pub(super) fn new(
        instance: xr::platform::VkInstance,
        physical_device: xr::platform::VkPhysicalDevice,
        device: xr::platform::VkDevice,
    ) -> XrResult<Allocator> {
        // SAFETY: the binding's live VkInstance.
        let table = unsafe { instance_table(instance as u64) }?;
        // SAFETY: the binding's physical device belongs to that instance.
        let memory_types = unsafe {
            table.get_physical_device_memory_properties(vk::PhysicalDevice::from_raw(
                physical_device as u64,
            ))
        };
        // SAFETY: the binding's live VkDevice, created from that instance.
        let device =
            unsafe { ash::Device::load(table.fp_v1_0(), vk::Device::from_raw(device as u64)) };
        Ok(Allocator { device, memory_types, memory: HashMap::new() })
    }

    fn memory_type(&self, bits: u32) -> Option<u32> {
        let n = self.memory_types.memory_type_count as usize;
        let types = &self.memory_types.memory_types[..n];
        let fits = |i: usize| bits & (1 << i) != 0;
        types
            .iter()
            .enumerate()
            .find(|(i, t)| {
                fits(*i) && t.property_flags.contains(vk::MemoryPropertyFlags::DEVICE_LOCAL)
            })
            .or_else(|| types.iter().enumerate().find(|(i, _)| fits(*i)))
            .map(|(i, _)| i as u32)
    }

    fn create_one(&mut self, p: &SwapchainParams) -> XrResult<u64> {
        let depth = matches!(p.format, 124..=130);
        let mut usage = vk::ImageUsageFlags::empty();
        let u = p.usage_flags;
        if u & 0x1 != 0 {
            usage |= vk::ImageUsageFlags::COLOR_ATTACHMENT;
        }
        if u & 0x2 != 0 {
            usage |= vk::ImageUsageFlags::DEPTH_STENCIL_ATTACHMENT;
        }
        if u & 0x4 != 0 {
            usage |= vk::ImageUsageFlags::STORAGE;
        }
        if u & 0x8 != 0 {
            usage |= vk::ImageUsageFlags::TRANSFER_SRC;
        }
        if u & 0x10 != 0 {
            usage |= vk::ImageUsageFlags::TRANSFER_DST;
        }
        if u & 0x20 != 0 {
            usage |= vk::ImageUsageFlags::SAMPLED;
        }
        if u & 0x80 != 0 {
            usage |= vk::ImageUsageFlags::INPUT_ATTACHMENT;
        }
        if usage.is_empty() {
            usage = if depth {
                vk::ImageUsageFlags::DEPTH_STENCIL_ATTACHMENT
            } else {
                vk::ImageUsageFlags::COLOR_ATTACHMENT
            };
        }
        let mut flags = vk::ImageCreateFlags::empty();
        if u & 0x40 != 0 {
            flags |= vk::ImageCreateFlags::MUTABLE_FORMAT;
        }
        if p.face_count == 6 {
            flags |= vk::ImageCreateFlags::CUBE_COMPATIBLE;
        }
        let info = vk::ImageCreateInfo::default()
            .flags(flags)
            .image_type(vk::ImageType::TYPE_2D)
            .format(vk::Format::from_raw(p.format as i32))
            .extent(vk::Extent3D { width: p.width, height: p.height, depth: 1 })
            .mip_levels(p.mip_count)
            .array_layers(p.array_size * p.face_count)
            .samples(vk::SampleCountFlags::TYPE_1)
            .tiling(vk::ImageTiling::OPTIMAL)
            .usage(usage)
            .sharing_mode(vk::SharingMode::EXCLUSIVE)
            .initial_layout(vk::ImageLayout::UNDEFINED);
        let fail = |_| xr::Result::ERROR_RUNTIME_FAILURE;
        // SAFETY: a valid create info on the app's live device.
        let image = unsafe { self.device.create_image(&info, None) }.map_err(fail)?;
        // SAFETY: the image was just created on this device.
        let req = unsafe { self.device.get_image_memory_requirements(image) };
        let Some(ty) = self.memory_type(req.memory_type_bits) else {
            // SAFETY: our own image, not in use.
            unsafe { self.device.destroy_image(image, None) };
            return Err(xr::Result::ERROR_RUNTIME_FAILURE);
        };
        let alloc =
            vk::MemoryAllocateInfo::default().allocation_size(req.size).memory_type_index(ty);
        // SAFETY: a valid allocation on the app's device.
        let mem = match unsafe { self.device.allocate_memory(&alloc, None) } {
            Ok(m) => m,
            Err(_) => {
                // SAFETY: our own image, not in use.
                unsafe { self.device.destroy_image(image, None) };
                return Err(xr::Result::ERROR_RUNTIME_FAILURE);
            }
        };
        // SAFETY: unbound image, fresh memory of a type the image accepts, offset 0.
        if unsafe { self.device.bind_image_memory(image, mem, 0) }.is_err() {
            // SAFETY: our own objects, not in use.
            unsafe {
                self.device.destroy_image(image, None);
                self.device.free_memory(mem, None);
            }
            return Err(xr::Result::ERROR_RUNTIME_FAILURE);
        }
        self.memory.insert(image.as_raw(), mem);
        Ok(image.as_raw())
    }
}

impl ImageAllocator for Allocator {
    fn create(&mut self, params: &SwapchainParams, count: usize) -> XrResult<Vec<u64>> {
        let mut out = Vec::with_capacity(count);
        for _ in 0..count {
            match self.create_one(params) {
                Ok(i) => out.push(i),
                Err(e) => {
                    self.destroy(&out);
                    return Err(e);
                }
            }
        }
        Ok(out)
    }

    fn destroy(&mut self, images: &[u64]) {
        for i in images {
            if let Some(mem) = self.memory.remove(i) {
                // SAFETY: our own image and memory; the app has stopped using the swapchain
                // (it is being destroyed). Waiting for the device first keeps in-flight
                // command buffers from touching freed memory.
                unsafe {
                    let _ = self.device.device_wait_idle();
                    self.device.destroy_image(vk::Image::from_raw(*i), None);
                    self.device.free_memory(mem, None);
                }
            }
        }
    }
}
