"""Registers and local memory per thread of afm's CUDA kernels, without a GPU.

    python benchmarks/kernel_resources.py [--arch 90] [--kernels field,trace,stepped,pairs]

Compiles the kernels ahead of time for one architecture (Warp's NVRTC, no driver needed)
and reads the counts from the cubin's ELF records: the register count (EIATTR_REGCOUNT)
and the frame size (EIATTR_FRAME_SIZE: the per-thread local memory, run-time-indexed
arrays and register spills). On a GPU host ``afm bench`` prints the same two numbers from
the loaded kernels; this script lets a change be judged where there is no GPU. Compiling
the tracer takes one to two minutes on a laptop.
"""

from __future__ import annotations

import argparse
import struct
import tempfile

import warp as wp

EIFMT_SVAL = 4  # record with a size and a value
EIATTR_FRAME_SIZE = 0x11
EIATTR_REGCOUNT = 0x2F


def cubin_resources(data: bytes) -> dict[str, dict[str, int]]:
    """{kernel symbol: {"registers": R, "local_bytes": L}} of the entry points in a cubin."""
    if data[:4] != b"\x7fELF" or data[4] != 2:
        raise ValueError("expected a 64-bit ELF cubin")
    (shoff,) = struct.unpack_from("<Q", data, 0x28)
    shentsize, shnum, shstrndx = struct.unpack_from("<HHH", data, 0x3A)
    secs = [struct.unpack_from("<IIQQQQIIQQ", data, shoff + i * shentsize) for i in range(shnum)]

    def name(table, off):
        start = secs[table][4] + off
        return data[start:data.index(b"\0", start)].decode()

    symtab = next(i for i, s in enumerate(secs) if s[1] == 2)  # SHT_SYMTAB
    sym_names = [name(secs[symtab][6], struct.unpack_from("<I", data, secs[symtab][4] + j * 24)[0])
                 for j in range(secs[symtab][5] // 24)]
    out: dict[str, dict[str, int]] = {}
    for s in secs:
        if not name(shstrndx, s[0]).startswith(".nv.info"):
            continue
        o, end = s[4], s[4] + s[5]
        while o < end:
            fmt, attr = data[o], data[o + 1]
            if fmt != EIFMT_SVAL:
                o += 4
                continue
            (size,) = struct.unpack_from("<H", data, o + 2)
            if attr in (EIATTR_REGCOUNT, EIATTR_FRAME_SIZE) and size == 8:
                sym, value = struct.unpack_from("<II", data, o + 4)
                key = "registers" if attr == EIATTR_REGCOUNT else "local_bytes"
                out.setdefault(sym_names[sym], {})[key] = value
            o += 4 + size
    return {k: v for k, v in out.items() if k.endswith("_cuda_kernel_forward")}


def kernel_sets():
    from afm.kernels import field as kf
    from afm.kernels import pairs as kp
    from afm.kernels import trace as kt
    from afm.kernels import trace_pairs as ktp

    return {
        "field": [("eval_velocity", kf.eval_velocity), ("eval_velocity_ifds", kf.eval_velocity_ifds),
                  ("eval_velocity_afm", kf.eval_velocity_afm), ("eval_velocity_afm_warm", kf.eval_velocity_afm_warm),
                  ("eval_velocity_afm_warm, <= 128 registers", kf.afm_warm_kernel(128)),
                  ("eval_velocity_afm_warm, <= 168 registers", kf.afm_warm_kernel(168)),
                  ("afm pairs: solve, revolution", kp.solve_pairs_kernel(kp.KIND_REVOLUTION, None, True)),
                  ("afm pairs: solve, general", kp.solve_pairs_kernel(kp.KIND_GENERAL, None, True)),
                  ("afm pairs: solve, revolution, every start", kp.solve_pairs_kernel(kp.KIND_REVOLUTION)),
                  ("afm pairs: solve, general, every start", kp.solve_pairs_kernel(kp.KIND_GENERAL)),
                  ("afm pairs: lean pairs, revolution", kp.lean_pairs_kernel(kp.KIND_REVOLUTION)),
                  ("afm pairs: lean pairs, general", kp.lean_pairs_kernel(kp.KIND_GENERAL)),
                  ("afm pairs: lean pairs, any kind", kp.lean_pairs_kernel(kp.KIND_ANY)), ("afm pairs: cold pairs", kp.cold_pairs),
                  ("afm pairs: combine, Table 1", kp.combine_pairs_kernel(7, 0b1111)),
                  ("ifds unrolled, 7 terms", kf.ifds_unrolled_kernel(7, False)),
                  ("ifds unrolled, 7 (Table 1: rows 0-3 ellipsoids)", kf.ifds_unrolled_kernel(7, False, 0b1111))],
        "trace": [("trace, Euler", kt.trace_kernel(kt.INTEGRATOR_EULER)), ("trace, RK4", kt.trace_kernel(kt.INTEGRATOR_RK4))],
        "stepped": [("step_light (loops)", kt.step_light), ("step_light (Table 1, unrolled)", kt.step_light_kernel(7, 0b1111)),
                    ("step_clear", kt.step_clear), ("step_full", kt.step_full)],
        "pairs": [("step_pairs, revolution", ktp.step_pairs_kernel(kp.KIND_REVOLUTION)),
                  ("step_pairs, general", ktp.step_pairs_kernel(kp.KIND_GENERAL)),
                  ("step_lean_pairs, revolution", ktp.step_lean_pairs_kernel((kp.KIND_REVOLUTION,))),
                  ("step_lean_pairs, general", ktp.step_lean_pairs_kernel((kp.KIND_GENERAL,))),
                  ("step_lean_pairs, both (Table 1)", ktp.step_lean_pairs_kernel((kp.KIND_REVOLUTION, kp.KIND_GENERAL))),
                  ("step_tail_pairs", ktp.step_tail_pairs), ("step_combine, Table 1", ktp.step_combine_kernel(7, 0b1111))]
        + [(f"{name}, <= {cap} registers", make(cap)) for cap in (128, 96, 80, 64) for name, make in (
            ("step_pairs, revolution", lambda c: ktp.step_pairs_kernel(kp.KIND_REVOLUTION, c)),
            ("step_pairs, general", lambda c: ktp.step_pairs_kernel(kp.KIND_GENERAL, c)),
            ("step_combine, Table 1", lambda c: ktp.step_combine_kernel(7, 0b1111, c)))],
    }


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arch", type=int, default=90, help="compute capability ×10 (90: H100, H200)")
    ap.add_argument("--kernels", default="field,trace,stepped,pairs", help="comma-separated: field, trace, stepped, pairs")
    args = ap.parse_args(argv)
    wp.init()
    sets = kernel_sets()
    print(f"# sm_{args.arch}, warp {wp.__version__}")
    print(f"{'kernel':32s} {'registers':>9s} {'local B':>8s}")
    compiled = {}  # module name -> resources of its kernels (one compile per module)
    for group in args.kernels.split(","):
        for label, kernel in sets[group]:
            if kernel.module.name not in compiled:
                with tempfile.TemporaryDirectory() as tmp:
                    paths = wp.compile_aot_module(kernel.module, arch=args.arch, module_dir=tmp, use_ptx=False)
                    compiled[kernel.module.name] = cubin_resources(open(paths[0], "rb").read())
            found = compiled[kernel.module.name]
            mine = [v for k, v in found.items() if k.startswith(kernel.get_mangled_name() + "_cuda")]
            r = mine[0] if mine else {}
            print(f"{label:32s} {r.get('registers', -1):9d} {r.get('local_bytes', -1):8d}", flush=True)


if __name__ == "__main__":
    main()
