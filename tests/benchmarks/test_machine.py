"""The machine settings of a benchmark process (benchmarks.machine): glibc allocator thresholds."""



def test_the_allocator_is_pinned_where_there_is_glibc():
    import platform

    from benchmarks.machine import pin_allocator

    assert pin_allocator() is (platform.libc_ver()[0] == "glibc")
