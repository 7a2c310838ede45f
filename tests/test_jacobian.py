"""The ideal model's closed-form Jacobian against torch's automatic differentiation."""

import numpy as np
import pytest
import torch as th

from sb3_photonic_snn.photonics.jacobian import ideal_jacobian
from sb3_photonic_snn.photonics.mesh import Topology


@pytest.mark.parametrize("name", ["paper", "svd"])
@pytest.mark.parametrize("n", [5, 6, 24])  # odd, even, and a mesh past the dense-product size
def test_closed_form_jacobian_is_autograds(name, n):
    topo = Topology.build(name, n)
    phases = np.random.default_rng(n).uniform(0, 4 * np.pi, topo.n_controls)
    matrix, jac = ideal_jacobian(topo, phases)
    p = th.as_tensor(phases)
    expected = th.autograd.functional.jacobian(topo.ideal_matrix, p, vectorize=True)
    np.testing.assert_allclose(matrix, topo.ideal_matrix(p).numpy(), atol=1e-13)
    np.testing.assert_allclose(jac, expected.reshape(n * n, -1).numpy(), atol=1e-13)
