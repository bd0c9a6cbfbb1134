"""Dense symmetric positive-definite solves (LAPACK Cholesky via scipy).

A matrix that is not positive definite raises :class:`HydroError` naming
where the factorisation failed, never a silent NaN.

Two ways in:

- :func:`spd_inverse`, :func:`spd_solve`: plain functions on new arrays,
  through scipy's f2py wrappers (which hold the GIL while LAPACK runs);
- :func:`potrf_potri`, :func:`potrf_potrs`: numba kernels that call the
  same LAPACK routines (``dpotrf``, ``dpotri``, ``dpotrs``, the Cholesky
  factorisation, inverse and solve; E. Anderson et al., *LAPACK Users'
  Guide*, 3rd ed., SIAM 1999) through the function pointers that
  ``scipy.linalg.cython_lapack`` exports, in place and with the GIL
  released. The simulation's step uses these, so that a dashboard's
  threads run Python while LAPACK works (scipy's f2py wrappers hold the GIL
  for the whole factorisation; a test checks that another thread runs
  during a step).

The kernels see a C-contiguous symmetric matrix as its Fortran transpose
(the same matrix) and work on the Fortran lower triangle, i.e. the C upper
triangle; the C lower triangle is neither read nor written.
"""

import llvmlite.binding as _llvm
import numpy as np
from numba import njit, types
from numba.extending import get_cython_function_address
from scipy.linalg import lapack

# LAPACK by symbol name, so that numba's on-disk cache holds no address:
# the symbols are registered (with this process's addresses) on import,
# before any cached kernel is loaded.
for _name in ("dpotrf", "dpotri", "dpotrs"):
    _llvm.add_symbol(f"granviz_{_name}",
                     get_cython_function_address("scipy.linalg.cython_lapack", _name))
_P = types.voidptr
# dpotrf(uplo, n, a, lda, info), dpotri(uplo, n, a, lda, info),
# dpotrs(uplo, n, nrhs, a, lda, b, ldb, info): every argument by pointer
_dpotrf = types.ExternalFunction("granviz_dpotrf", types.void(_P, _P, _P, _P, _P))
_dpotri = types.ExternalFunction("granviz_dpotri", types.void(_P, _P, _P, _P, _P))
_dpotrs = types.ExternalFunction("granviz_dpotrs",
                                 types.void(_P, _P, _P, _P, _P, _P, _P, _P))
_LOWER = 76  # ord("L"): the Fortran lower triangle = the C upper triangle


class HydroError(ArithmeticError):
    """The hydrodynamic matrix of a configuration is not positive definite."""


def check_info(info, what):
    if info > 0:
        raise HydroError(
            f"{what} is not positive definite (leading minor {info} of the "
            f"in-plane matrix, sphere {(info - 1) // 2}); the configuration may "
            "overlap or be singular")
    if info < 0:
        raise HydroError(f"LAPACK rejected argument {-info} while factoring {what}")


@njit(cache=True, nogil=True)
def potrf_potri(a, n):
    """Replace the leading (n, n) block of a by its inverse, in place.

    Parameters
    ----------
    a : (m, m) float64 array, C-contiguous, m >= n
        Symmetric positive definite in its leading block; only the C upper
        triangle of that block is read, and it receives the inverse's.
    n : int

    Returns
    -------
    int
        LAPACK's ``info``: 0 on success, k > 0 if the leading minor of
        order k is not positive definite (then a is partly overwritten).
    """
    uplo = np.array([_LOWER], np.uint8)
    iv = np.array([n, a.shape[1], 0], np.int32)  # n, lda, info
    _dpotrf(uplo.ctypes, iv[0:].ctypes, a.ctypes, iv[1:].ctypes, iv[2:].ctypes)
    if iv[2] != 0:
        return iv[2]
    _dpotri(uplo.ctypes, iv[0:].ctypes, a.ctypes, iv[1:].ctypes, iv[2:].ctypes)
    return iv[2]


@njit(cache=True, nogil=True)
def potrf_potrs(a, n, b):
    """Solve a[:n, :n] x = b in place: b becomes x, a its Cholesky factor.

    Parameters
    ----------
    a : (m, m) float64 array, C-contiguous, m >= n
        Symmetric positive definite in its leading block (C upper triangle
        read).
    n : int
    b : (n,) float64 array
        Right-hand side, overwritten by the solution.

    Returns
    -------
    int
        LAPACK's ``info`` (see :func:`potrf_potri`).
    """
    uplo = np.array([_LOWER], np.uint8)
    iv = np.array([n, a.shape[1], 0, 1, n], np.int32)  # n, lda, info, nrhs, ldb
    _dpotrf(uplo.ctypes, iv[0:].ctypes, a.ctypes, iv[1:].ctypes, iv[2:].ctypes)
    if iv[2] != 0:
        return iv[2]
    _dpotrs(uplo.ctypes, iv[0:].ctypes, iv[3:].ctypes, a.ctypes, iv[1:].ctypes,
            b.ctypes, iv[4:].ctypes, iv[2:].ctypes)
    return iv[2]


def spd_inverse(m, what="the mobility matrix"):
    """Inverse of the symmetric positive-definite m (n, n), as a new array.

    Only one triangle of the result is filled in by LAPACK; it is mirrored
    so the result is the full symmetric inverse.
    """
    c, info = lapack.dpotrf(m, lower=1, clean=0, overwrite_a=0)
    check_info(info, what)
    inv, info = lapack.dpotri(c, lower=1, overwrite_c=1)
    check_info(info, what)
    il = np.tril(inv)
    return il + np.tril(il, -1).T


def spd_solve(a, b, what="the resistance matrix"):
    """Solve a x = b for symmetric positive-definite a; a is not modified."""
    c, info = lapack.dpotrf(a, lower=1, clean=0, overwrite_a=0)
    check_info(info, what)
    x, info = lapack.dpotrs(c, b, lower=1)
    check_info(info, what)
    return x
