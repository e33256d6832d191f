"""Deployment: controllers as standalone C (CasADi code generation, a header, a driver, a Makefile).

- ``export_c(fn, out_dir, meta=..., loop=...)``: any CasADi Function (module ``codegen``);
- ``export_lqr(problem, speed, out_dir, dt, road=...)``: the LQR gain and its closed loop (module ``lqr_c``);
- ``export_nmpc(nm, out_dir, road=..., speed=...)``: the NMPC's RTI step, its helpers and its closed loop
  (module ``nmpc_c``).
"""

from .codegen import CODEGEN, DRIVER, HEADER, ExportMeta, export_c, io_sizes, read_records, write_records
from .lqr_c import export_lqr, lqr_step_function
from .nmpc_c import PREVIEW_DOC, export_nmpc, nmpc_loop_function

__all__ = ["ExportMeta", "export_c", "export_lqr", "export_nmpc", "lqr_step_function",
           "nmpc_loop_function", "PREVIEW_DOC", "read_records",
           "write_records", "io_sizes", "HEADER", "CODEGEN", "DRIVER"]
