"""C code generation for the controllers (CasADi ``CodeGenerator``): packages, the SLMC's Function, the MPC and
EKF packages (:mod:`msplab.codegen.mpc`, float through :mod:`msplab.codegen.daqp_source`), the onboard
controllers (the SLMC, :mod:`msplab.codegen.onboard_mpc`)."""

from msplab.codegen.controller import GeneratedSLMC
from msplab.codegen.package import CodegenError, Package, build, load_function, read_package, run_program, write_package
from msplab.codegen.slmc import slmc_function, write_slmc_package

__all__ = [
    "CodegenError", "GeneratedSLMC", "Package", "build", "load_function", "read_package", "run_program",
    "slmc_function", "write_package", "write_slmc_package",
]
