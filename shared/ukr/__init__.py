"""Unsupervised Kernel Regression (UKR) for manipulation manifolds.

Implements the UKR of Steffen, Haschke and Ritter, "Towards Dextrous Manipulation
Using Manipulation Manifolds" (IROS 2008), Section II, with the follow-up work's
periodic latent dimensions and structural penalties for sequences:

* :func:`objective` - the leave-K-out reconstruction error and its exact gradient
  (:func:`objective_reference` is the plain implementation it is checked against);
* :func:`order_penalty`, :func:`constancy_penalty` - structural penalties;
* :class:`UKR` - the estimator, a scikit-learn transformer (``fit`` / ``transform`` /
  ``inverse_transform`` / ``score``; ``init="given"`` with ``fit(X, X0=...)``);
* :func:`load` and the ``UKR`` methods ``save`` / ``to_dict`` / ``to_bytes`` - the
  ``mm-ukr`` file format (``docs/ukr.md``), with :class:`UKRFormatError` on bad input;
* :func:`limit_blas_threads` - run numpy's BLAS on fewer threads for a block of code.
"""

from ._blas import limit_blas_threads
from ._estimator import UKR
from ._exceptions import NotFittedError, UKRFormatError
from ._objective import objective, objective_reference
from ._penalties import constancy_penalty, order_penalty
from ._serialise import FORMAT_NAME, FORMAT_VERSION, load

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "UKR",
    "NotFittedError",
    "UKRFormatError",
    "constancy_penalty",
    "limit_blas_threads",
    "load",
    "objective",
    "objective_reference",
    "order_penalty",
]
