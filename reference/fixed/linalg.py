"""Small matrix kernels of the controller program, written once for both backends.

Matrices are lists of rows (row-major lists). Every result is a named signal of the backend
(its Q format comes from the scaling plan in fixed point); the order of every sum is the order
written here, and the generated C keeps it.
"""

from __future__ import annotations

import functools

#: a pivot smaller than this (in real units) flags the matrix as singular
PIVOT_MIN = 1e-6


@functools.lru_cache(maxsize=256)
def pivot_threshold(f_left: int, pivot_min: float = PIVOT_MIN) -> int:
    """The smallest pivot magnitude accepted, as a word of the working format (at least 1)."""
    return max(1, round(pivot_min * 2**f_left))


def matvec(backend, site: str, matrix, f_matrix, vector, f_vector) -> list:
    """matrix @ vector, one rounding per element."""
    return [backend.lincomb(site, [(a, f_matrix, x, f_vector)
                                   for a, x in zip(row, vector, strict=True)])
            for row in matrix]


def identity(backend, size: int, f_out) -> list[list]:
    one = 1.0 if not backend.fixed else 1 << f_out
    return [[one if i == j else 0 * one for j in range(size)] for i in range(size)]


def gauss_jordan_solve(backend, site: str, matrix, f_matrix, rhs, f_rhs,
                       pivot_min: float = PIVOT_MIN, back_substitution: bool = False):
    """The solution X of ``matrix @ X = rhs`` by Gauss-Jordan elimination with partial pivoting.

    ``rhs`` has one row per row of the matrix and any number of columns. The working copy of
    the matrix is the signal ``site.left``, the right-hand side becoming the solution
    ``site.right`` (the result's format). Pivot rows are chosen by largest magnitude, the first
    on ties. The pivot row is scaled by the pivot's reciprocal ``site.pivot_inverse`` (one
    division per column instead of one per element: divisions are the dearest operation on a
    32-bit core). Returns ``(solution, ok)``; ``ok`` is False, and the solution meaningless,
    when a pivot is smaller than ``pivot_min``.

    ``back_substitution``: Gaussian elimination instead: each column eliminated below its pivot
    only, then, from the last row up, each row of the solution as one sum rounded once,
    ``x_row = b_row - sum_{c > row} U_row,c x_c`` (the pivot rows are already scaled to a unit
    diagonal): about a third fewer products for a large matrix (n^3/3 + n^2/2 in place of
    n^3/2 for one column), and one rounding per element of the solution in the back
    substitution.
    """
    size = len(matrix)
    left_site, right_site = f"{site}.left", f"{site}.right"
    recip_site = f"{site}.pivot_inverse"
    f_left, f_right = backend.frac(left_site), backend.frac(right_site)
    f_recip = backend.frac(recip_site)
    one = 1.0 if not backend.fixed else 1
    left = [[backend.lincomb(left_site, [(a, f_matrix)]) for a in row] for row in matrix]
    right = [[backend.lincomb(right_site, [(v, f_rhs)]) for v in row] for row in rhs]
    columns = len(right[0])
    threshold = pivot_min if not backend.fixed else pivot_threshold(f_left, pivot_min)
    for col in range(size):
        pivot_row = col
        for row in range(col + 1, size):
            if abs(left[row][col]) > abs(left[pivot_row][col]):
                pivot_row = row
        if abs(left[pivot_row][col]) < threshold:
            return right, False
        if pivot_row != col:
            left[col], left[pivot_row] = left[pivot_row], left[col]
            right[col], right[pivot_row] = right[pivot_row], right[col]
        recip = backend.divide(recip_site, one, 0, left[col][col], f_left)
        for j in range(col + 1, size):
            left[col][j] = backend.product(left_site, left[col][j], f_left, recip, f_recip)
        for j in range(columns):
            right[col][j] = backend.product(right_site, right[col][j], f_right, recip, f_recip)
        for row in range(col + 1, size) if back_substitution else range(size):
            if row == col:
                continue
            factor = left[row][col]
            for j in range(col + 1, size):
                left[row][j] = backend.add_product(left_site, left[row][j], f_left, -factor,
                                                   f_left, left[col][j], f_left)
            _eliminate_right(backend, right_site, right, row, col, factor, f_left, f_right)
    if back_substitution:        # x_row = b_row - sum_{c > row} U_row,c x_c, one rounding each
        for row in range(size - 2, -1, -1):
            for j in range(columns):
                right[row][j] = backend.lincomb(
                    right_site, [(right[row][j], f_right)]
                    + [(-left[row][c], f_left, right[c][j], f_right)
                       for c in range(row + 1, size)])
    return right, True


def _eliminate_right(backend, right_site, right, row, col, factor, f_left, f_right) -> None:
    """right[row] -= factor * right[col], one rounding per element (``right_site``)."""
    for j in range(len(right[row])):
        right[row][j] = backend.add_product(right_site, right[row][j], f_right, -factor, f_left,
                                            right[col][j], f_right)


def gauss_jordan_inverse(backend, site: str, matrix, f_matrix, pivot_min: float = PIVOT_MIN):
    """Inverse of a square matrix: :func:`gauss_jordan_solve` with the identity (in the
    format of ``site.right``) as the right-hand side. Returns ``(inverse, ok)``."""
    f_right = backend.frac(f"{site}.right")
    return gauss_jordan_solve(backend, site, matrix, f_matrix,
                              identity(backend, len(matrix), f_right), f_right, pivot_min)
