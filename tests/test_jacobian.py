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


@pytest.mark.parametrize("name", ["paper", "svd"])
@pytest.mark.parametrize("n", [2, 3])  # the smallest meshes: svd n=2 is one column per mesh
def test_closed_form_jacobian_on_the_smallest_meshes(name, n):
    topo = Topology.build(name, n)
    phases = np.random.default_rng(n).uniform(0, 4 * np.pi, topo.n_controls).tolist()  # a list is taken
    matrix, jac = ideal_jacobian(topo, phases)
    p = th.as_tensor(phases, dtype=th.float64)
    expected = th.autograd.functional.jacobian(topo.ideal_matrix, p)
    np.testing.assert_allclose(matrix, topo.ideal_matrix(p).numpy(), atol=1e-13)
    np.testing.assert_allclose(jac, expected.reshape(n * n, -1).numpy(), atol=1e-13)


def test_mesh_derivatives_with_any_left_and_right_factors():
    """``left @ O @ right`` and its derivative in each angle, against autograd, for rectangular factors."""
    from sb3_photonic_snn.photonics.jacobian import mesh_derivatives, mesh_product
    from sb3_photonic_snn.photonics.mesh import MeshLayout, mesh_matrix, rotation_blocks

    layout = MeshLayout.rectangular(4)
    gen = np.random.default_rng(0)
    theta, left, right = gen.uniform(0, 4 * np.pi, 6), gen.normal(size=(2, 4)), gen.normal(size=(4, 3))

    def product(t):
        return th.as_tensor(left) @ mesh_matrix(layout, rotation_blocks(t)) @ th.as_tensor(right)

    full, slopes = mesh_derivatives(layout, theta, left, right)
    expected = th.autograd.functional.jacobian(product, th.as_tensor(theta))
    np.testing.assert_allclose(full, product(th.as_tensor(theta)).numpy(), atol=1e-13)
    np.testing.assert_allclose(slopes, expected.permute(2, 0, 1).numpy(), atol=1e-13)
    o = mesh_matrix(layout, rotation_blocks(th.as_tensor(theta))).numpy()
    np.testing.assert_allclose(mesh_product(layout, theta, right), o @ right, atol=1e-13)
