"""The numba cache guard (``jit.drop_stale_caches``): numba checks a cached kernel against its
own file only, so a change to any kernel folder's source must drop every kernel cache of the
package, and nothing else; an unchanged package keeps them."""

from elastic_anim import jit


def layout(root):
    """A package with both kernel folders, a cached kernel in each, a bytecode file and a
    file of someone else's in a cache folder."""
    (root / "jit.py").write_text("# options\n")
    files = {}
    for folder in jit.KERNEL_FOLDERS:
        cache = root / folder / "__pycache__"
        cache.mkdir(parents=True)
        (root / folder / "kernel.py").write_text("def f():\n    return 1\n")
        for name in ("kernel.f-1.py311.nbi", "kernel.f-1.py311.1.nbc", "kernel.cpython-311.pyc", "notes.txt"):
            (cache / name).write_text("x")
            files[f"{folder}/{name}"] = cache / name
    return files


def numba_files(files):
    return {k for k, p in files.items() if p.exists() and p.suffix in (".nbi", ".nbc")}


def test_a_changed_kernel_source_drops_every_kernel_cache_and_nothing_else(tmp_path):
    files = layout(tmp_path)
    everything = set(files)
    # no digest yet (caches of unknown sources): dropped, the digest written
    assert jit.drop_stale_caches(str(tmp_path))
    assert not numba_files(files)
    assert {k for k, p in files.items() if p.exists()} == {k for k in everything if k.endswith((".pyc", ".txt"))}
    # caches written again from these sources are kept while nothing changes
    for p in files.values():
        p.write_text("x")
    assert not jit.drop_stale_caches(str(tmp_path))
    assert not jit.drop_stale_caches(str(tmp_path))
    assert numba_files(files) == {k for k in everything if k.endswith((".nbi", ".nbc"))}
    # one callee's source changes in one folder: the other folder's callers go too
    (tmp_path / "bem" / "kernel.py").write_text("def f():\n    return 2\n")
    assert jit.drop_stale_caches(str(tmp_path))
    assert not numba_files(files)
    assert all(files[k].exists() for k in everything if k.endswith((".pyc", ".txt")))
    # so does a new kernel module
    for p in files.values():
        p.write_text("x")
    assert not jit.drop_stale_caches(str(tmp_path))
    (tmp_path / "dynamics" / "new_kernel.py").write_text("X = 1\n")
    assert jit.drop_stale_caches(str(tmp_path))


def test_a_package_it_cannot_write_is_left_as_it_is(tmp_path, monkeypatch):
    """Where the caches cannot be removed (a read-only install; simulated, as root may write
    anything) nothing is reported removed and no digest is written, so a later run that can
    write still drops them."""
    files = layout(tmp_path)

    def refuse(path):
        raise PermissionError(path)

    with monkeypatch.context() as m:
        m.setattr(jit.os, "remove", refuse)
        assert not jit.drop_stale_caches(str(tmp_path))
    assert all(p.exists() for p in files.values())
    assert not (tmp_path / "__pycache__" / jit.DIGEST_FILE).exists()
    assert jit.drop_stale_caches(str(tmp_path))
