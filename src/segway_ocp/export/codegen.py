"""Standalone C from CasADi Functions: CasADi's code generation plus a header, a wrapper, a driver, a Makefile.

``export_c`` writes a folder that builds with ``make -C DIR`` (gcc ``-Wall -Werror -O2``, C99, libm only):

- ``segway_codegen.c/.h``: CasADi's code generation of the controller step (and of the closed-loop sample,
  when given), ``with_header``, no ``main``;
- ``segway_controller.h``: the sizes of every input and output, the bounds, the sample time and the constants
  of the design as macros, the work-array sizes of the generated code (``*_work``: sz_arg, sz_res, sz_iw,
  sz_w), the documentation of every input (the road preview included) and the prototypes;
- ``segway_controller.c``: ``segway_controller_step(...)`` with named arguments over static work arrays sized
  by the header: nothing is allocated at run time (the generated code calls no allocator; ``memset`` and libm
  only);
- ``driver.c``: ``./driver replay IN OUT N`` evaluates the step on N recorded input records, ``./driver loop
  Z0 OUT N`` runs N samples of the closed loop (controller and plant in C), ``./driver compare Y REF TOL``
  prints the largest difference between the loop's inputs and the ones a Python run recorded, against a
  tolerance (exit status 1 beyond it), ``./driver bench IN N REPS`` prints the time per step [ns] on the
  recorded inputs. With a recorded run (``export_c``'s ``reference``), ``make run`` runs the loop and then the
  comparison.

Files exchanged with the driver are raw little-endian float64: a record is the concatenation of the inputs
(or outputs) in order, each column-major (numpy: ``a.ravel(order="F")``).
"""

from __future__ import annotations

import math
import re
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from ..results import write_text_atomic

__all__ = ["ExportMeta", "export_c", "write_records", "read_records", "io_sizes", "HEADER", "CODEGEN", "DRIVER"]

HEADER = "segway_controller.h"  #: the header a vehicle's code includes
CODEGEN = "segway_codegen"  #: stem of CasADi's generated source and header
DRIVER = "driver"  #: the driver executable built by the Makefile
_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_CFLAGS = "-Wall -Werror -O2 -std=c99"
REFERENCE = "u_python.bin"  #: the inputs the Python run applied, (samples, 2) raw float64, for ``make run``
#: ``make run``'s tolerance on max |u_C - u_Python| relative to max(1, max |u_Python|) (rounding only) [-]
REFERENCE_RTOL = 1e-9


@dataclass(frozen=True, kw_only=True)
class ExportMeta:
    """What the header says about an exported controller.

    Attributes
    ----------
    dt : float
        Sample time of the controller [s].
    u_max : (2,) array
        Input bounds |tau| <= u_max[0], |tau_w| <= u_max[1] [N m].
    description : str
        One paragraph: what the step computes.
    docs : dict
        Input or output name -> documentation (units, layout); every name of the Function should have one.
    constants : dict
        Name -> number or array: extra macros (``SEGWAY_<NAME>``; arrays as initialiser lists with a
        ``_LEN``), e.g. the gain or the horizon.
    loop_doc : str
        What the closed-loop sample ``(z, k) -> (z_next, y)`` holds in z and y (when one is exported).
    """

    dt: float
    u_max: tuple
    description: str
    docs: dict = field(default_factory=dict)
    constants: dict = field(default_factory=dict)
    loop_doc: str = ""


def io_sizes(fn: ca.Function) -> tuple[list[int], list[int]]:
    """Numbers of entries of every input and output of ``fn`` (dense)."""
    return [fn.numel_in(i) for i in range(fn.n_in())], [fn.numel_out(j) for j in range(fn.n_out())]


def _check_function(fn, what: str) -> None:
    if not isinstance(fn, ca.Function):
        raise ValueError(f"{what} = {fn!r} is not allowed; expected a casadi.Function")
    if not _IDENT.match(fn.name()) or fn.name().startswith("segway_"):
        raise ValueError(f"{what} name {fn.name()!r} is not allowed; expected a C identifier not starting "
                         "with 'segway_'")
    names = fn.name_in() + fn.name_out()
    for n in names:
        if not _IDENT.match(n):
            raise ValueError(f"{what} input/output name {n!r} is not allowed; expected a C identifier")
    if len(set(names)) != len(names):
        raise ValueError(f"{what} has repeated input/output names {names}; expected distinct names")
    for i in range(fn.n_in()):
        if not fn.sparsity_in(i).is_dense():
            raise ValueError(f"{what} input {fn.name_in(i)!r} is sparse; expected dense inputs")
    for j in range(fn.n_out()):
        if not fn.sparsity_out(j).is_dense():
            raise ValueError(f"{what} output {fn.name_out(j)!r} is sparse; expected dense outputs")


def _check_loop(loop, fn) -> None:
    _check_function(loop, "loop")
    if (loop.name_in() != ["z", "k"] or loop.name_out() != ["z_next", "y"] or loop.numel_in(1) != 1
            or loop.numel_in(0) != loop.numel_out(0)):
        raise ValueError(f"loop {loop.name()!r} is {loop}; expected (z[nz], k) -> (z_next[nz], y[ny])")
    if loop.name() == fn.name():
        raise ValueError(f"loop and step are both named {fn.name()!r}; expected distinct names")


def _num(v: float) -> str:
    v = float(v)
    if not math.isfinite(v):
        raise ValueError(f"constant {v!r} is not allowed in a C header; expected a finite number")
    return repr(v) if "e" in repr(v) or "." in repr(v) else repr(v) + ".0"


def _macro(prefix: str, name: str, value) -> list[str]:
    key = f"{prefix}_{name.upper()}"
    if not _IDENT.match(key):
        raise ValueError(f"constant name {name!r} is not allowed; expected a C identifier")
    a = np.asarray(value)
    if a.ndim == 0:
        if np.issubdtype(a.dtype, np.integer):
            return [f"#define {key} {int(a)}"]
        return [f"#define {key} {_num(a)}"]
    flat = a.astype(float).ravel(order="F")
    lines = [f"#define {key}_LEN {flat.size}"]
    if a.ndim == 2:
        lines.append(f"#define {key}_ROWS {a.shape[0]}  /* column-major */")
    lines.append(f"#define {key} {{" + ", ".join(_num(v) for v in flat) + "}")
    return lines


def _comment(text: str, indent: str = " * ") -> list[str]:
    return [(indent + ln).rstrip() for ln in text.strip().splitlines()] if text.strip() else []


def _work_sizes(cg_header: str, name: str) -> dict:
    """Work-array sizes of the generated code, as the generated header states them."""
    out = {}
    for key in ("SZ_ARG", "SZ_RES", "SZ_IW", "SZ_W"):
        m = re.search(rf"#define {re.escape(name)}_{key} (\d+)", cg_header)
        if m is None:  # pragma: no cover - depends on the CasADi version
            raise RuntimeError(f"CasADi's header does not state {name}_{key}; cannot size the work arrays")
        out[key] = max(1, int(m.group(1)))  # never a zero-length array
    return out


def _io_macros(tag: str, fn: ca.Function) -> list[str]:
    lines = []
    for kind, n, name, size in (("IN", fn.n_in(), fn.name_in, fn.size_in), ("OUT", fn.n_out(), fn.name_out,
                                                                             fn.size_out)):
        total = 0
        for i in range(n):
            r, c = size(i)
            key = f"SEGWAY_{tag}_{kind}_{name(i).upper()}"
            lines.append(f"#define {key}_ROWS {r}")
            lines.append(f"#define {key}_COLS {c}")
            lines.append(f"#define {key}_LEN {r * c}")
            total += r * c
        lines.append(f"#define SEGWAY_{tag}_{kind}_LEN {total}  /* one record: all {kind.lower()}puts in order */")
    return lines


def _work_macros(tag: str, work: dict) -> list[str]:
    return [f"#define SEGWAY_{tag}_{k} {v}" for k, v in work.items()]


def _docs(fn: ca.Function, docs: dict) -> list[str]:
    lines = []
    for kind, n, name, size in (("input", fn.n_in(), fn.name_in, fn.size_in),
                                ("output", fn.n_out(), fn.name_out, fn.size_out)):
        for i in range(n):
            r, c = size(i)
            lines.append(f" * {kind} {name(i)} [{r} x {c}]:")
            lines += _comment(docs.get(name(i), "(undocumented)"), " *     ")
    return lines


def _prototype(fname: str, fn: ca.Function) -> str:
    args = [f"const double *{n}" for n in fn.name_in()] + [f"double *{n}" for n in fn.name_out()]
    return f"int {fname}(" + ", ".join(args) + ")"


def _entries(fn, loop, extra) -> list[tuple[str, str, ca.Function]]:
    """(macro tag, C name of the wrapper, Function) of every exported Function."""
    out = [("STEP", "segway_controller_step", fn)]
    out += [(f.name().upper(), f"segway_{f.name()}", f) for f in extra]
    if loop is not None:
        out.append(("LOOP", "segway_loop_step", loop))
    tags = [e[0] for e in out]
    if len(set(tags)) != len(tags):
        raise ValueError(f"exported Functions {[e[2].name() for e in out]} clash; expected distinct names, none "
                         "called 'step' or 'loop'")
    return out


def _header(entries, meta: ExportMeta, work: dict) -> str:
    lines = ["/* segway_controller.h: the exported controller step of segway_ocp (generated; do not edit).",
             " *"]
    lines += _comment(meta.description)
    for tag, cname, f in entries:
        if tag == "LOOP":
            continue
        lines += [" *", f" * {cname}: CasADi's {f.name()} (code generation in {CODEGEN}.c)"]
        lines += _docs(f, meta.docs)
    lines += [" *", " * Arrays are column-major (CasADi's layout). Work arrays are static, sized by the",
              " * SEGWAY_*_SZ_* macros below (from the generated *_work()); nothing is allocated at run time.",
              " * segway_controller_check_work() returns 1 if the generated code needs no more than that.",
              " * Return value of the step functions: 0 on success (CasADi's convention).", " */",
              "#ifndef SEGWAY_CONTROLLER_H", "#define SEGWAY_CONTROLLER_H", "",
              f"#define SEGWAY_DT {_num(meta.dt)}  /* sample time [s] */",
              f"#define SEGWAY_TAU_MAX {_num(meta.u_max[0])}  /* |tau| bound [N m] */",
              f"#define SEGWAY_TAU_W_MAX {_num(meta.u_max[1])}  /* |tau_w| bound [N m] */"]
    for name, value in meta.constants.items():
        lines += _macro("SEGWAY", name, value)
    for tag, cname, f in entries:
        lines.append("")
        if tag == "LOOP":
            lines += ["/* closed-loop sample (z, k) -> (z_next, y): controller and plant in C, for the driver."]
            lines += _comment(meta.loop_doc) + _docs(f, meta.docs) + [" */"]
        lines += _io_macros(tag, f) + _work_macros(tag, work[f.name()])
    lines.append("")
    lines += [_prototype(cname, f) + ";" for _, cname, f in entries]
    lines += ["int segway_controller_check_work(void);", "", "#endif /* SEGWAY_CONTROLLER_H */", ""]
    return "\n".join(lines)


def _wrapper_body(tag: str, fname: str, fn: ca.Function) -> list[str]:
    t = tag.lower()
    lines = [f"static const casadi_real *{t}_arg[SEGWAY_{tag}_SZ_ARG];",
             f"static casadi_real *{t}_res[SEGWAY_{tag}_SZ_RES];",
             f"static casadi_int {t}_iw[SEGWAY_{tag}_SZ_IW];",
             f"static casadi_real {t}_w[SEGWAY_{tag}_SZ_W];", "",
             _prototype(fname, fn) + " {"]
    lines += [f"    {t}_arg[{i}] = {n};" for i, n in enumerate(fn.name_in())]
    lines += [f"    {t}_res[{j}] = {n};" for j, n in enumerate(fn.name_out())]
    lines += [f"    return {fn.name()}({t}_arg, {t}_res, {t}_iw, {t}_w, 0);", "}", ""]
    return lines


def _work_check(tag: str, fn: ca.Function) -> str:
    return (f"    if ({fn.name()}_work(&a, &r, &i, &w) != 0 || a > SEGWAY_{tag}_SZ_ARG || r > SEGWAY_{tag}_SZ_RES"
            f" || i > SEGWAY_{tag}_SZ_IW || w > SEGWAY_{tag}_SZ_W) return 0;")


def _wrapper(entries) -> str:
    lines = ["/* segway_controller.c: the step over static work arrays (generated; do not edit). */",
             f'#include "{HEADER}"', f'#include "{CODEGEN}.h"', "",
             "/* the header's double is CasADi's casadi_real */",
             "typedef char segway_real_is_double[sizeof(casadi_real) == sizeof(double) ? 1 : -1];", ""]
    for tag, cname, f in entries:
        lines += _wrapper_body(tag, cname, f)
    lines += ["int segway_controller_check_work(void) {", "    casadi_int a, r, i, w;"]
    lines += [_work_check(tag, f) for tag, _, f in entries]
    lines += ["    return 1;", "}", ""]
    return "\n".join(lines)


def _call(fname: str, fn: ca.Function, ins: str, outs: str) -> str:
    args, off = [], 0
    for i in range(fn.n_in()):
        args.append(f"{ins} + {off}")
        off += fn.numel_in(i)
    off = 0
    for j in range(fn.n_out()):
        args.append(f"{outs} + {off}")
        off += fn.numel_out(j)
    return f"{fname}(" + ", ".join(args) + ")"


_DRIVER_HEAD = r"""/* driver.c: the exported controller on recorded inputs or in closed loop (generated; do not edit).
 *
 *   ./driver replay IN OUT N     N records of the step's inputs (SEGWAY_STEP_IN_LEN doubles each) -> outputs
 *   ./driver loop Z0 OUT N       N closed-loop samples from z0 (SEGWAY_LOOP_IN_Z_LEN doubles) -> y per sample
 *   ./driver compare Y REF TOL   max |u_C - u_Python| of the loop's y against the recorded inputs REF (2 each)
 *   ./driver bench IN N REPS     time per step [ns] over N recorded records, each evaluated REPS times
 *
 * Files are raw float64 in the machine's byte order. Only static buffers: no allocation.
 */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <math.h>
#include <time.h>
#include "segway_controller.h"

static double in_buf[SEGWAY_STEP_IN_LEN];
static double out_buf[SEGWAY_STEP_OUT_LEN];

static int fail(const char *what) {
    fprintf(stderr, "driver: %s\n", what);
    return 1;
}

static long count(const char *text) {
    char *end;
    long n = strtol(text, &end, 10);
    return (*end != '\0' || n < 0) ? -1 : n;
}

static double now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return 1e9 * (double)ts.tv_sec + (double)ts.tv_nsec;
}
"""


def _driver(fn, loop, u_offset: int = 6) -> str:
    step = _call("segway_controller_step", fn, "in_buf", "out_buf")
    lines = [_DRIVER_HEAD,
             "static int replay(FILE *in, FILE *out, long n) {",
             "    long k;",
             "    for (k = 0; k < n; ++k) {",
             "        if (fread(in_buf, sizeof(double), SEGWAY_STEP_IN_LEN, in) != SEGWAY_STEP_IN_LEN)"
             " return fail(\"short input file\");",
             f"        if ({step} != 0) return fail(\"step returned an error\");",
             "        if (fwrite(out_buf, sizeof(double), SEGWAY_STEP_OUT_LEN, out) != SEGWAY_STEP_OUT_LEN)"
             " return fail(\"write failed\");",
             "    }", "    return 0;", "}", "",
             "static int bench(FILE *in, long n, long reps) {",
             "    long k, j;", "    double total = 0.0, t0;",
             "    for (k = 0; k < n; ++k) {",
             "        if (fread(in_buf, sizeof(double), SEGWAY_STEP_IN_LEN, in) != SEGWAY_STEP_IN_LEN)"
             " return fail(\"short input file\");",
             "        t0 = now_ns();",
             f"        for (j = 0; j < reps; ++j) if ({step} != 0) return fail(\"step returned an error\");",
             "        total += now_ns() - t0;", "    }",
             "    printf(\"ns_per_step %.1f\\n\", total / (double)(n * reps));", "    return 0;", "}", ""]
    if loop is not None:
        lstep = _call("segway_loop_step", loop, "lin", "lout")
        lines += ["static double lin[SEGWAY_LOOP_IN_LEN];", "static double lout[SEGWAY_LOOP_OUT_LEN];", "",
                  "static int run_loop(FILE *in, FILE *out, long n) {", "    long k;",
                  "    if (fread(lin, sizeof(double), SEGWAY_LOOP_IN_Z_LEN, in) != SEGWAY_LOOP_IN_Z_LEN)"
                  " return fail(\"short z0 file\");",
                  "    for (k = 0; k < n; ++k) {",
                  "        lin[SEGWAY_LOOP_IN_Z_LEN] = (double)k;",
                  f"        if ({lstep} != 0) return fail(\"loop step returned an error\");",
                  "        memcpy(lin, lout, sizeof(double) * SEGWAY_LOOP_IN_Z_LEN);",
                  "        if (fwrite(lout + SEGWAY_LOOP_OUT_Z_NEXT_LEN, sizeof(double), SEGWAY_LOOP_OUT_Y_LEN, out)"
                  " != SEGWAY_LOOP_OUT_Y_LEN) return fail(\"write failed\");",
                  "    }", "    return 0;", "}", ""] + _compare_source(u_offset)
    lines += _driver_main(loop is not None)
    return "\n".join(lines)


def _compare_source(u_offset: int) -> list[str]:
    """C of ``./driver compare Y REF TOL``: the loop's inputs (y at ``u_offset``) against the recorded ones, sample by
    sample while REF lasts; prints the largest difference [N m], the first sample beyond TOL and pass or FAIL."""
    return [
        "static double y_rec[SEGWAY_LOOP_OUT_Y_LEN];", "static double u_ref[2];", "",
        "static int compare(FILE *y, FILE *ref, double tol) {",
        "    long n = 0, first = -1;", "    double worst = 0.0, d;", "    int j, finite = 1, ok;",
        "    while (fread(u_ref, sizeof(double), 2, ref) == 2) {",
        "        if (fread(y_rec, sizeof(double), SEGWAY_LOOP_OUT_Y_LEN, y) != SEGWAY_LOOP_OUT_Y_LEN)",
        "            return fail(\"the loop's output holds fewer samples than the recorded inputs\");",
        "        for (j = 0; j < 2; ++j) {",
        f"            d = fabs(y_rec[{int(u_offset)} + j] - u_ref[j]);",
        "            if (d != d) finite = 0; else if (d > worst) worst = d;",
        "            if (first < 0 && !(d <= tol)) first = n;",
        "        }",
        "        ++n;", "    }",
        "    ok = finite && n > 0 && worst <= tol;",
        "    printf(\"C closed loop against the recorded Python inputs: max |u_C - u_Python| = %.3g N m over %ld \"",
        "           \"samples (tolerance %.3g N m): %s\\n\", worst, n, tol, ok ? \"pass\" : \"FAIL\");",
        "    if (!finite) printf(\"  a difference is not finite\\n\");",
        "    if (first >= 0) printf(\"  first beyond the tolerance at sample %ld (t = %g s)\\n\", first,"
        " (double)first * SEGWAY_DT);",
        "    return ok ? 0 : 1;", "}", ""]


def _compare_main() -> list[str]:
    return ["    if (strcmp(argv[1], \"compare\") == 0 && argc == 5) {",
            "        FILE *ref = fopen(argv[3], \"rb\");",
            "        char *end;", "        double tol = strtod(argv[4], &end);",
            "        if (*end != '\\0' || !(tol >= 0)) return fail(\"TOL must be a number >= 0\");",
            "        in = fopen(argv[2], \"rb\");",
            "        if (in == NULL || ref == NULL) return fail(\"cannot open the loop's output or the recorded inputs\");",
            "        rc = compare(in, ref, tol);", "        fclose(in);", "        fclose(ref);", "        return rc;",
            "    }"]


def _driver_main(has_loop: bool) -> list[str]:
    loop_branch = ["    } else if (strcmp(argv[1], \"loop\") == 0 && argc == 5) {",
                   "        rc = run_loop(in, out, n);"] if has_loop else []
    return ["int main(int argc, char **argv) {",
            "    FILE *in, *out = NULL;", "    long n;", "    int rc;",
            "    if (!segway_controller_check_work()) return fail(\"work arrays too small for the generated code\");",
            "    if (argc < 5) return fail(\"usage: driver replay IN OUT N | loop Z0 OUT N | compare Y REF TOL | bench IN "
            "N REPS\");",
            *(_compare_main() if has_loop else []),
            "    in = fopen(argv[2], \"rb\");", "    if (in == NULL) return fail(\"cannot open the input file\");",
            "    if (strcmp(argv[1], \"bench\") == 0) {",
            "        n = count(argv[3]);",
            "        rc = (n < 1 || count(argv[4]) < 1) ? fail(\"N and REPS must be integers >= 1\") :"
            " bench(in, n, count(argv[4]));",
            "        fclose(in);", "        return rc;", "    }",
            "    n = count(argv[4]);", "    if (n < 0) return fail(\"N must be an integer >= 0\");",
            "    out = fopen(argv[3], \"wb\");", "    if (out == NULL) return fail(\"cannot open the output file\");",
            "    if (strcmp(argv[1], \"replay\") == 0) {", "        rc = replay(in, out, n);",
            *loop_branch,
            "    } else {", "        rc = fail(\"unknown mode (replay, loop, bench)\");", "    }",
            "    fclose(in);", "    if (fclose(out) != 0) rc = fail(\"write failed\");", "    return rc;", "}", ""]


def _makefile(samples: int | None, tol: float | None = None) -> str:
    check = [] if tol is None else [f"\t./{DRIVER} compare y.bin {REFERENCE} $(TOL)"]
    run = [] if samples is None else [
        f"N = {samples}", *([] if tol is None else [
            "# largest |u_C - u_Python| [N m] that passes: rounding only (1e-9 x max(1, max |u_Python|))",
            f"TOL = {_num(tol)}"]), "", f"run: {DRIVER}", f"\t./{DRIVER} loop z0.bin y.bin $(N)", *check, ""]
    return "\n".join([
        "# Build the exported controller and its driver (generated; do not edit).",
        "CC = gcc",
        f"CFLAGS ?= {_CFLAGS}",
        f"SRC = {DRIVER}.c segway_controller.c {CODEGEN}.c",
        "",
        f"{DRIVER}: $(SRC) {HEADER} {CODEGEN}.h",
        "\t$(CC) $(CFLAGS) -o $@ $(SRC) -lm",
        "",
        f"segway_controller.o: segway_controller.c {HEADER} {CODEGEN}.h",
        "\t$(CC) $(CFLAGS) -c -o $@ segway_controller.c",
        "",
        *run,
        "clean:",
        f"\trm -f {DRIVER} *.o y.bin",
        "",
        ".PHONY: clean run",
        ""])


def _readme(entries, loop, compared: bool = False) -> str:
    fn = entries[0][2]
    lines = ["Standalone C of a segway_ocp controller (generated by segway_ocp.export; do not edit).", "",
             f"  {HEADER}          sizes, bounds, sample time, constants, the documentation of every input",
             "  segway_controller.c         the step over static work arrays (no allocation at run time)",
             f"  {CODEGEN}.c/.h     CasADi's code generation of {', '.join(e[2].name() for e in entries)}",
             f"  {DRIVER}.c                    replay / loop / bench driver;  Makefile (gcc {_CFLAGS})", "",
             "Build and use:", f"  make                       builds ./{DRIVER}",
             f"  ./{DRIVER} replay IN OUT N   evaluates {fn.name()} on N records of raw float64 inputs"]
    if loop is not None:
        lines.append("  make run                   runs the closed loop from z0.bin, y.bin per sample")
    if compared:
        lines += [f"                             and compares its inputs with the Python run's ({REFERENCE}):",
                  "                             max |u_C - u_Python| [N m], pass within the Makefile's TOL",
                  f"  ./{DRIVER} compare Y REF TOL  the same comparison for any loop output Y"]
    lines += [f"  ./{DRIVER} bench IN N REPS   time per step [ns]", "",
              f"On the vehicle: compile segway_controller.c and {CODEGEN}.c with your code, include {HEADER}",
              "and call segway_controller_step(...) once per SEGWAY_DT seconds (not reentrant: one controller",
              "per process, the work arrays are static).", ""]
    return "\n".join(lines)


def _generate(functions) -> tuple[str, str]:
    """CasADi's code generation of ``functions`` into one source and header: (source, header) text."""
    with tempfile.TemporaryDirectory(prefix="segway_ocp_export_") as tmp:
        cg = ca.CodeGenerator(CODEGEN, {"with_header": True, "main": False, "casadi_real": "double"})
        for f in functions:
            cg.add(f)
        cg.generate(str(Path(tmp)) + "/")
        return (Path(tmp, f"{CODEGEN}.c").read_text(encoding="utf-8"),
                Path(tmp, f"{CODEGEN}.h").read_text(encoding="utf-8"))


def export_c(fn: ca.Function, out_dir, *, meta: ExportMeta, loop: ca.Function | None = None,
             extra=(), z0=None, samples: int | None = None, reference=None, u_offset: int = 6) -> Path:
    """Write ``fn`` (and optionally helpers and a closed-loop sample) as standalone C into ``out_dir``.

    Parameters
    ----------
    fn : casadi.Function
        The controller step, dense inputs and outputs with C-identifier names (e.g. ``(t, x) -> u`` or
        ``(x0, ref, preview, plan, u_prev) -> (u0, plan_out, status, ...)``); wrapped as
        ``segway_controller_step``.
    out_dir : path
        Folder to write (created; files in it are replaced one by one, atomically).
    meta : ExportMeta
        Sample time, bounds, documentation and constants for the header.
    loop : casadi.Function, optional
        ``loop(z[nz], k) -> (z_next[nz], y[ny])``: one closed-loop sample (controller and plant), for
        ``./driver loop``. It should call ``fn`` so that the loop runs the exported step's code.
    extra : sequence of casadi.Function
        Helpers the controller needs beside the step (e.g. the plan shift), wrapped as ``segway_<name>``.
    z0 : (nz,) array, optional
        Start of the closed loop, written to ``z0.bin``; with ``samples``, ``make -C out_dir run`` runs it.
    samples : int, optional
        Samples of ``make run`` (written to ``y.bin``).
    reference : (n, 2) array, optional
        The inputs [N m] a Python run of the same loop applied at its first n samples (n <= ``samples``;
        ``SimResult.u[:, :n].T``), written to ``u_python.bin``: ``make run`` then prints max |u_C - u_Python|
        [N m] and passes within ``REFERENCE_RTOL`` x max(1, max |u_Python|) (the Makefile's ``TOL``).
    u_offset : int
        Where the applied input starts in the loop's ``y``: after the plant's state (6, or 7 with slip).

    Returns
    -------
    Path
        ``out_dir``; ``make -C out_dir`` builds ``out_dir/driver`` (module notes).
    """
    _check_function(fn, "fn")
    for f in extra:
        _check_function(f, "extra")
    if loop is not None:
        _check_loop(loop, fn)
    if not (math.isfinite(meta.dt) and meta.dt > 0):
        raise ValueError(f"meta.dt = {meta.dt!r} is not allowed; expected a sample time > 0 [s]")
    if len(meta.u_max) != 2:
        raise ValueError(f"meta.u_max = {meta.u_max!r} is not allowed; expected 2 bounds [N m]")
    if z0 is not None and (loop is None or np.size(z0) != loop.numel_in(0)):
        raise ValueError(f"z0 has {np.size(z0)} entries; expected a loop and as many entries as its state z")
    ref, tol = _reference(reference, loop, z0, samples, u_offset)
    entries = _entries(fn, loop, extra)
    src, hdr = _generate([e[2] for e in entries])
    work = {f.name(): _work_sizes(hdr, f.name()) for _, _, f in entries}
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = {f"{CODEGEN}.c": src, f"{CODEGEN}.h": hdr, HEADER: _header(entries, meta, work),
             "segway_controller.c": _wrapper(entries), f"{DRIVER}.c": _driver(fn, loop, u_offset),
             "Makefile": _makefile(samples if (loop is not None and z0 is not None) else None, tol),
             "README.txt": _readme(entries, loop, ref is not None)}
    for name, text in files.items():
        write_text_atomic(out / name, text)
    if z0 is not None:
        write_records(out / "z0.bin", [(np.asarray(z0, dtype=float),)])
    if ref is not None:
        write_records(out / REFERENCE, [(row,) for row in ref])
    return out


def _reference(reference, loop, z0, samples, u_offset: int):
    """The recorded inputs (n, 2) [N m] checked, and ``make run``'s tolerance on them [N m]; (None, None)."""
    if reference is None:
        return None, None
    ref = np.asarray(reference, dtype=float)
    if loop is None or z0 is None or samples is None or loop.numel_out(1) < u_offset + 2:
        raise ValueError("reference needs a loop whose y holds the state and the input, z0 and samples")
    if ref.ndim != 2 or ref.shape[1] != 2 or not 0 < ref.shape[0] <= samples or not np.all(np.isfinite(ref)):
        raise ValueError(f"reference of shape {ref.shape} is not allowed; expected (n, 2) finite inputs [N m], "
                         f"1 <= n <= samples = {samples}")
    return ref, REFERENCE_RTOL * max(1.0, float(np.max(np.abs(ref))))


def write_records(path, records) -> Path:
    """Write driver input records (a sequence of tuples of arrays, one tuple per record) as raw float64."""
    flat = [np.concatenate([np.asarray(a, dtype=float).ravel(order="F") for a in rec]) for rec in records]
    data = np.concatenate(flat) if flat else np.zeros(0)
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    data.astype(float).tofile(tmp)  # the machine's byte order, as the driver reads it
    tmp.replace(path)
    return path


def read_records(path, fn: ca.Function, *, outputs: bool = True) -> list[np.ndarray]:
    """Read a driver output (or input) file of ``fn``'s records: one (n_records, numel) array per output."""
    sizes = io_sizes(fn)[1 if outputs else 0]
    data = np.fromfile(Path(path), dtype=float)
    width = sum(sizes)
    if width == 0 or data.size % width:
        raise ValueError(f"{path}: {data.size} numbers is not a whole number of records of {width}")
    data = data.reshape(-1, width)
    cols = np.cumsum([0] + sizes)
    return [data[:, cols[i]:cols[i + 1]] for i in range(len(sizes))]
