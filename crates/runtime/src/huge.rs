//! Large lookup tables on 2 MiB pages.
//!
//! A renderer's per-pixel ray map (2.4 MB) or a set of background images is read a few rows
//! at a time, each row on another 4 KiB page. At 30 Hz the caches and TLB are cold again by
//! the next frame, and every page costs a page walk (in a virtual machine a two-level one).
//! [`HugeBuf`] holds such a table in anonymous memory aligned to 2 MiB and asks the kernel
//! for transparent huge pages on it (`MADV_HUGEPAGE`), so the whole table is one or two TLB
//! entries. Where the kernel refuses, the buffer still works on small pages.
//!
//! [`prefetch`] asks for memory about to be read (the next rows of a table or a frame): the
//! hardware prefetcher follows a stream only within a 4 KiB page.

use std::ops::{Deref, DerefMut};

/// Hints the CPU to bring `items` into the cache (a hint: no effect on what is read).
pub fn prefetch<T>(items: &[T]) {
    #[cfg(target_arch = "x86_64")]
    {
        let start = items.as_ptr() as usize;
        let end = start + std::mem::size_of_val(items);
        for at in (start & !63..end).step_by(64) {
            // SAFETY: prefetching is a hint that never faults; the line is within `items`.
            unsafe {
                std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(
                    at as *const i8,
                );
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = items;
}

/// The huge page size asked for.
pub const HUGE_PAGE: usize = 2 << 20;

/// A fixed-length buffer of `T` on 2 MiB-aligned anonymous memory.
pub struct HugeBuf<T: Copy> {
    base: *mut libc::c_void,
    map_len: usize,
    data: *mut T,
    len: usize,
    huge: bool,
}

// SAFETY: HugeBuf owns its mapping exclusively, like a Vec<T>.
unsafe impl<T: Copy + Send> Send for HugeBuf<T> {}
// SAFETY: shared access only reads, like &[T].
unsafe impl<T: Copy + Sync> Sync for HugeBuf<T> {}

impl<T: Copy> HugeBuf<T> {
    /// `len` copies of `value`. If the kernel refuses the advice the buffer is on small
    /// pages ([`Self::huge`] says which); a failed mapping aborts, as a failed allocation
    /// does.
    pub fn filled(len: usize, value: T) -> Self {
        let bytes = (len * std::mem::size_of::<T>()).max(1);
        let body = bytes.div_ceil(HUGE_PAGE) * HUGE_PAGE;
        let map_len = body + HUGE_PAGE;
        // SAFETY: an anonymous private mapping; the arguments are valid for mmap.
        let base = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                map_len,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_PRIVATE | libc::MAP_ANONYMOUS,
                -1,
                0,
            )
        };
        assert!(
            base != libc::MAP_FAILED,
            "mapping {map_len} bytes for a lookup table failed: {}",
            std::io::Error::last_os_error()
        );
        let aligned = (base as usize).next_multiple_of(HUGE_PAGE);
        // SAFETY: [aligned, aligned + body) lies within the mapping just made.
        let huge =
            unsafe { libc::madvise(aligned as *mut libc::c_void, body, libc::MADV_HUGEPAGE) == 0 };
        let data = aligned as *mut T;
        assert!(
            (data as usize).is_multiple_of(std::mem::align_of::<T>()),
            "2 MiB alignment serves any T"
        );
        for i in 0..len {
            // SAFETY: i < len, and len elements fit in `body` bytes from `data`.
            unsafe { data.add(i).write(value) };
        }
        Self {
            base,
            map_len,
            data,
            len,
            huge,
        }
    }

    /// A copy of `items`.
    pub fn from_slice(items: &[T]) -> Self
    where
        T: Default,
    {
        let mut b = Self::filled(items.len(), T::default());
        b.copy_from_slice(items);
        b
    }

    /// Whether the kernel took the huge page advice.
    pub fn huge(&self) -> bool {
        self.huge
    }
}

impl<T: Copy> Deref for HugeBuf<T> {
    type Target = [T];
    fn deref(&self) -> &[T] {
        // SAFETY: `data` holds `len` initialised elements for the buffer's lifetime.
        unsafe { std::slice::from_raw_parts(self.data, self.len) }
    }
}

impl<T: Copy> DerefMut for HugeBuf<T> {
    fn deref_mut(&mut self) -> &mut [T] {
        // SAFETY: as in deref, and &mut self is exclusive.
        unsafe { std::slice::from_raw_parts_mut(self.data, self.len) }
    }
}

impl<T: Copy> Drop for HugeBuf<T> {
    fn drop(&mut self) {
        // SAFETY: the mapping was made by `filled` with this base and length.
        unsafe {
            libc::munmap(self.base, self.map_len);
        }
    }
}

impl<T: Copy + Default> Clone for HugeBuf<T> {
    fn clone(&self) -> Self {
        Self::from_slice(self)
    }
}

impl<T: Copy + std::fmt::Debug> std::fmt::Debug for HugeBuf<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "HugeBuf(len {}, huge {})", self.len, self.huge)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn anon_huge_kb() -> u64 {
        std::fs::read_to_string("/proc/self/smaps_rollup")
            .unwrap_or_default()
            .lines()
            .find_map(|l| l.strip_prefix("AnonHugePages:"))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
            .unwrap_or(0)
    }

    #[test]
    fn a_buffer_holds_its_values_on_aligned_huge_pages() {
        let before = anon_huge_kb();
        let mut b = HugeBuf::filled(3 << 20, 7u16);
        assert_eq!(b.len(), 3 << 20);
        assert!(b.iter().all(|&v| v == 7));
        assert_eq!(b.as_ptr() as usize % HUGE_PAGE, 0);
        b[12345] = 9;
        let c = b.clone();
        assert_eq!(c[12345], 9);
        assert_eq!(c[12344], 7);
        let thp = std::fs::read_to_string("/sys/kernel/mm/transparent_hugepage/enabled")
            .unwrap_or_default();
        if b.huge() && !thp.contains("[never]") {
            // 6 MiB of u16 touched, twice: at least one whole 2 MiB page each
            assert!(
                anon_huge_kb() >= before + 2048,
                "no huge pages were given ({before} kB before)"
            );
        }
        let empty = HugeBuf::<u8>::filled(0, 0);
        assert!(empty.is_empty());
    }
}
