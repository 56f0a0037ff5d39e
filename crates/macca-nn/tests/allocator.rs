//! `TunedAllocator`: while it lives a large block comes from the heap and its
//! memory stays in the process when freed; after it, the memory goes back and
//! glibc maps such a block again. Its own test binary without the test harness,
//! so that it runs on the main thread (the setting is process-wide, and the
//! main thread's heap is the one a job's updates use).

#[repr(C)]
#[derive(Default)]
struct Mallinfo2 {
    arena: usize,
    ordblks: usize,
    smblks: usize,
    hblks: usize,
    hblkhd: usize,
    usmblks: usize,
    fsmblks: usize,
    uordblks: usize,
    fordblks: usize,
    keepcost: usize,
}

extern "C" {
    fn mallinfo2() -> Mallinfo2;
}

/// Bytes in mapped blocks, and free bytes the heap holds.
fn mapped_and_kept() -> (usize, usize) {
    // SAFETY: mallinfo2 only reads the allocator's counters.
    let m = unsafe { mallinfo2() };
    (m.hblkhd, m.fordblks)
}

/// The process's resident bytes.
fn resident() -> usize {
    let statm = std::fs::read_to_string("/proc/self/statm").expect("/proc/self/statm");
    let pages: usize = statm
        .split_whitespace()
        .nth(1)
        .and_then(|v| v.parse().ok())
        .expect("resident pages");
    pages * 4096
}

const BLOCK: usize = 64 << 20;

fn touch(v: &mut [u8]) {
    for i in (0..v.len()).step_by(4096) {
        v[i] = 1;
    }
    std::hint::black_box(&v);
}

fn main() {
    large_blocks_stay_in_the_heap_only_while_the_guard_lives();
    println!("test large_blocks_stay_in_the_heap_only_while_the_guard_lives ... ok");
}

fn large_blocks_stay_in_the_heap_only_while_the_guard_lives() {
    let (mapped0, _) = mapped_and_kept();
    let before_drop;
    {
        let _kept = macca_nn::TunedAllocator::new();
        let mut v = vec![0u8; BLOCK];
        touch(&mut v);
        let (mapped, _) = mapped_and_kept();
        assert!(mapped < mapped0 + BLOCK, "a 64 MB block was mapped under the guard");
        drop(v);
        let (_, kept) = mapped_and_kept();
        assert!(
            kept >= BLOCK,
            "the freed block left the heap under the guard ({kept} bytes kept)"
        );
        before_drop = resident();
    }
    let after = resident();
    assert!(
        after + BLOCK / 2 < before_drop,
        "the guard's drop did not give the kept memory back ({before_drop} then {after} bytes resident)"
    );
    let mut v = vec![0u8; BLOCK];
    touch(&mut v);
    let (mapped, _) = mapped_and_kept();
    assert!(
        mapped >= mapped0 + BLOCK,
        "a 64 MB block came from the heap after the guard"
    );
}
