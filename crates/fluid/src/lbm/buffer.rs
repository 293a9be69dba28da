//! A zero-initialised, 64-byte aligned array: the population lattices start on a cache
//! line, so that the kernel's full-line stores are aligned. Arrays of at least
//! [`HUGE_PAGE`] bytes start on a 2 MiB boundary and ask Linux for transparent huge pages
//! (`madvise(MADV_HUGEPAGE)`, effective where THP is in "madvise" or "always" mode) before
//! their pages are first touched (measured 8-10 % faster on the 55^3 lattices with and
//! without particles of docs/performance.md, whose links read populations scattered over
//! every plane of the lattice).

use std::alloc::{Layout, alloc, alloc_zeroed, dealloc, handle_alloc_error};
use std::ops::{Deref, DerefMut};
use std::ptr::NonNull;

pub const ALIGN: usize = 64;

/// Size and alignment of a transparent huge page on x86-64 and AArch64 Linux (4 KiB base
/// pages), bytes.
pub const HUGE_PAGE: usize = 2 << 20;

pub struct AlignedBuf<T: Copy> {
    /// the allocation
    ptr: NonNull<T>,
    /// values before the array's first one (see [`AlignedBuf::zeroed_skewed`])
    skew: usize,
    len: usize,
}

// SAFETY: the buffer owns its memory like a Vec<T>
unsafe impl<T: Copy + Send> Send for AlignedBuf<T> {}
unsafe impl<T: Copy + Sync> Sync for AlignedBuf<T> {}

impl<T: Copy> AlignedBuf<T> {
    /// `len` zero bytes of `T` (all supported `T` are floats, whose zero bits are 0.0).
    pub fn zeroed(len: usize) -> Self {
        Self::zeroed_skewed(len, 0)
    }

    /// As [`AlignedBuf::zeroed`], the array starting `skew` values after the allocation's
    /// aligned start (`skew * size_of::<T>()` must be a multiple of [`ALIGN`]): a second
    /// lattice skewed by half a 4 KiB page keeps its populations off the 4 KiB-aliased
    /// addresses of the first's (see `Lbm::new`).
    pub fn zeroed_skewed(len: usize, skew: usize) -> Self {
        assert!(
            (skew * std::mem::size_of::<T>()).is_multiple_of(ALIGN),
            "skew off the alignment"
        );
        let layout = Self::layout(len + skew);
        let ptr = if layout.size() == 0 {
            NonNull::<T>::dangling().as_ptr()
        } else if layout.align() == HUGE_PAGE {
            // SAFETY: the layout has non-zero size
            let p = unsafe { alloc(layout) };
            if p.is_null() {
                handle_alloc_error(layout);
            }
            #[cfg(target_os = "linux")]
            // SAFETY: [p, p + size) is this allocation, page aligned; the advice only
            // changes how its pages are backed (a refusal leaves 4 KiB pages)
            unsafe {
                libc::madvise(p as *mut libc::c_void, layout.size(), libc::MADV_HUGEPAGE);
            }
            // SAFETY: valid for size bytes; the first touch after the advice
            unsafe { std::ptr::write_bytes(p, 0, layout.size()) };
            p as *mut T
        } else {
            // SAFETY: the layout has non-zero size
            let p = unsafe { alloc_zeroed(layout) } as *mut T;
            NonNull::new(p)
                .unwrap_or_else(|| handle_alloc_error(layout))
                .as_ptr()
        };
        // SAFETY: non-null (checked above, or dangling for size 0)
        let ptr = unsafe { NonNull::new_unchecked(ptr) };
        AlignedBuf { ptr, skew, len }
    }

    fn layout(len: usize) -> Layout {
        let bytes = len * std::mem::size_of::<T>();
        let align = if bytes >= HUGE_PAGE { HUGE_PAGE } else { ALIGN };
        Layout::from_size_align(bytes, align).expect("lattice size")
    }
}

impl<T: Copy> Drop for AlignedBuf<T> {
    fn drop(&mut self) {
        let layout = Self::layout(self.len + self.skew);
        if layout.size() != 0 {
            // SAFETY: allocated in `zeroed` with this layout
            unsafe { dealloc(self.ptr.as_ptr() as *mut u8, layout) };
        }
    }
}

impl<T: Copy> Deref for AlignedBuf<T> {
    type Target = [T];
    fn deref(&self) -> &[T] {
        // SAFETY: the allocation holds skew + len initialised elements
        unsafe { std::slice::from_raw_parts(self.ptr.as_ptr().add(self.skew), self.len) }
    }
}

impl<T: Copy> DerefMut for AlignedBuf<T> {
    fn deref_mut(&mut self) -> &mut [T] {
        // SAFETY: the allocation holds skew + len initialised elements, uniquely borrowed
        unsafe { std::slice::from_raw_parts_mut(self.ptr.as_ptr().add(self.skew), self.len) }
    }
}
