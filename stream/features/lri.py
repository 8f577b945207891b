"""Linear rotation-invariant (LRI) coordinates of a skeleton, per frame.

Lipman et al. (2005) give every vertex of a mesh a local frame built from its
1-ring and describe the mesh by how neighbouring frames relate. The thesis
treats the joints of each frame as such a mesh; here the mesh is the bone
graph. For a joint ``i`` with neighbours (parent first, then children):

- ``N``, the normal. Three or more neighbours: the normalised fan sum
  ``sum_k e_k x e_(k+1)`` over consecutive neighbour edges, cyclically, in a
  fixed order (the neighbours' angular order around the joint in the rest
  pose, so the fan is a simple polygon and never a bow-tie that cancels).
  Two neighbours: the bend-plane normal ``a x b`` of the incoming and the
  outgoing bone, blended towards a normal carried from the parent (below).
  Edges are unit bone directions, so bone lengths do not weight the normal.
- ``b1``, the edge to the reference neighbour (the parent; for the root, its
  first child with a frame) projected on the tangent plane and normalised;
  ``b2 = N x b1``. ``F_i = [b1, b2, N]`` (columns) is a rotation.
- The joint's 9 values: the connection coefficients ``vec(F_ref^T F_i)``.
  Optionally 3 more, the edge coefficients ``F_ref^T (x_i - x_ref)``.
- A leaf (one neighbour) has no normal of its own: it carries its bone
  direction in its neighbour's frame, 3 values.

All values depend only on relative geometry, so they are invariant to a
global rotation and translation; all but the edge coefficients are also
invariant to scale.

Straight limbs. The bend normal ``n = a x b`` of unit bones has length
``sin(theta)``; it vanishes, then flips, as a limb passes through straight.
Some blend with a reference is needed, and topology limits what any blend
can do: a normal that is continuous for every pose and equals the bend
normal (with its own sign) for every large bend cannot exist (the map from
bend to normal would have to wind once around the boundary circle of the
disk of bends and still extend over the disk). Blends that keep the bend
normal's sign (``n + 0.34 m``) move the problem to one bend where the sum
vanishes, and blends that align its sign with a reference (``(n.m) n +
0.34^2 m``) to a band where the sign switches. Measured over all shared
files (steps of more than 0.5 in any coefficient between consecutive
frames): 745 and 1922 such jumps for those two, 221 for the blend below, 82
for the carried normal alone; they sat at 20 degrees of bend, and at feet
and hands whose bend axis is perpendicular to the carried normal. The
normal used keeps the sum away from zero instead:

    N = normalise(n + (lambda + |n|) m),    lambda = 1,

where ``m`` is the parent's normal carried to this joint (parallel
transport along the chain: rotated by the smallest rotation taking the
parent's bone to this one; from a branching parent, projected on the plane
normal to the bone). Since ``|n| < lambda + |n|``, the sum never vanishes:

- as the bend goes to zero, ``N`` goes to ``m``; where the bend normal is
  parallel to ``m`` (either sign), ``N`` is the bend normal;
- otherwise ``N`` is ``m`` tilted towards the bend normal, by at most
  ``atan(1 / sqrt(lambda (2 + lambda)))`` (30 degrees for ``lambda = 1``);
- it is Lipschitz in the pose: ``|d(sum)| <= 2 |dn|`` and ``|sum| >=
  lambda``, so ``N`` turns at most ``2 / lambda`` radians per radian that
  the bend turns, through straight or anywhere else.

``blend=0`` gives the plain bend normal, which flips.

Shapes: ``positions`` (T, J, 3) -> features (T, D), D = 9 x joints with a
reference frame + 3 x leaves (+ 3 x joints with a frame, with edges).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import SupportsInt

import numpy as np
from numpy.typing import NDArray

from replay.kinematics import tree_depth
from replay.skeleton import Skeleton, body_root
from stream.features import lri_frame
from stream.features.vec3 import EPS, apply, cross, dot, fan_steps, perpendicular, products, unit

__all__ = ["BLEND", "LRI", "compile_now", "feature_graph", "feature_joints"]

#: ``lambda`` of the straight-limb blend (see the module docstring).
BLEND = 1.0


def _ints(arrays) -> list[NDArray]:
    return [np.ascontiguousarray(a, dtype=np.intp) for a in arrays]


def feature_graph(
    skeleton: Skeleton, end_sites: bool = False, zero_length: bool = False
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """The joints that are vertices of the feature mesh, and their parents.

    Returns ``joints`` (V,), skeleton indices in skeleton order, and
    ``parent`` (V,), the vertex each hangs from (-1 for the body root).

    Left out: the chain above the pelvis (:func:`~replay.skeleton.body_root`,
    e.g. Bandai's static ``joint_Root``) and end sites (unless ``end_sites``).
    Joints that always sit where another vertex is are merged into it (unless
    ``zero_length``): a zero-length bone into its parent, and siblings with the
    same offset into the first of them (ASF skeletons start the neck and both
    clavicles at the same point of the thorax). Their children hang from the
    vertex they were merged into.
    """
    root = body_root(skeleton)
    n = skeleton.n_joints
    below = np.zeros(n, dtype=bool)
    below[root] = True
    for j in range(root + 1, n):
        below[j] = below[skeleton.parents[j]]
    candidate = below if end_sites else below & ~skeleton.end_site
    scale = max(float(np.linalg.norm(skeleton.offsets, axis=1).max()), EPS)
    tol = 1e-6 * scale
    vertex_of = np.full(n, -1, dtype=np.intp)  # joint -> the vertex it is (or was merged into)
    joints: list[int] = []
    parent: list[int] = []
    for j in range(root, n):
        if not candidate[j]:
            continue
        p = skeleton.parents[j]
        while p >= 0 and vertex_of[p] < 0:
            p = skeleton.parents[p]
        pv = int(vertex_of[p]) if p >= 0 and j != root else -1
        if pv >= 0 and not zero_length:
            offset = skeleton.offsets[j]
            if np.linalg.norm(offset) <= tol:
                vertex_of[j] = pv
                continue
            twin = next(
                (
                    v
                    for v, (jj, pp) in enumerate(zip(joints, parent))
                    if pp == pv
                    and skeleton.parents[jj] == skeleton.parents[j]
                    and np.linalg.norm(skeleton.offsets[jj] - offset) <= tol
                ),
                None,
            )
            if twin is not None:
                vertex_of[j] = twin
                continue
        vertex_of[j] = len(joints)
        joints.append(j)
        parent.append(pv)
    return np.array(joints, dtype=np.intp), np.array(parent, dtype=np.intp)


def feature_joints(skeleton: Skeleton, end_sites: bool = False, zero_length: bool = False) -> NDArray[np.intp]:
    """The skeleton joints that are vertices of the feature mesh (:func:`feature_graph`)."""
    return feature_graph(skeleton, end_sites, zero_length)[0]


# Vectors are stored component-major, (3, n, T): stream/features/vec3.py.


@dataclass(frozen=True, eq=False)
class _Level:
    """Joints with two neighbours at one depth: their normals need their parents' first."""

    v: NDArray  # vertex
    p: NDArray  # parent vertex
    c: NDArray  # child vertex
    transport: NDArray  # (n, 1) bool: parent is a chain joint with a parent itself


class LRI:
    """LRI features for one skeleton; call it on positions (T, J, 3).

    ``end_sites`` and ``zero_length`` keep joints :func:`feature_joints`
    leaves out; ``edges`` adds the 3 edge coefficients per framed joint;
    ``blend`` is ``lambda`` of the straight-limb blend. With numba there, a lone frame and (with
    ``compiled``: the live processor's choice) every block go through a compiled loop; offline a
    clip is one block, and numba's import would cost more than it saves.
    """

    def __init__(
        self,
        skeleton: Skeleton,
        *,
        end_sites: bool = False,
        zero_length: bool = False,
        edges: bool = False,
        blend: float = BLEND,
        compiled: bool = False,
    ) -> None:
        self.skeleton = skeleton
        self.joints, parent = feature_graph(skeleton, end_sites=end_sites, zero_length=zero_length)
        self.edges = edges
        self.blend = float(blend)
        nv = len(self.joints)
        self.parent = parent
        children = [list(np.flatnonzero(parent == k)) for k in range(nv)]
        neighbours = [([int(parent[k])] if parent[k] >= 0 else []) + [int(c) for c in children[k]] for k in range(nv)]
        self.degree = np.array([len(n) for n in neighbours])
        self._rest = self._rest_positions()
        self._fans(neighbours)
        self._chains(neighbours, children)
        self._references(neighbours, children)
        self._build_tables()
        self._one = self.frame_tables() if lri_frame.AVAILABLE and not edges else None
        self.compiled = compiled and self._one is not None

    def _fans(self, neighbours: list[list[int]]) -> None:
        """Branching joints (three or more neighbours): their fan pairs in rest-pose angular order."""
        branch = np.flatnonzero(self.degree >= 3)
        owner, first, second = [], [], []
        for row, k in enumerate(branch):
            ring = self._angular_order(self._rest, int(k), neighbours[int(k)])
            for a, b in zip(ring, ring[1:] + ring[:1]):
                owner.append(row)
                first.append(a)
                second.append(b)
        self._branch = branch
        self._fan_owner = np.array(owner, dtype=np.intp)
        self._fan_a = np.array(first, dtype=np.intp)
        self._fan_b = np.array(second, dtype=np.intp)
        self._fan_steps = fan_steps(self._fan_owner)

    def _chains(self, neighbours: list[list[int]], children: list) -> None:
        """Two-neighbour joints, grouped by depth (parents first); those at the root apart."""
        parent, degree = self.parent, self.degree
        depth = tree_depth(parent)
        chain = [k for k in range(len(self.joints)) if degree[k] == 2]
        self._chain_roots = np.array([k for k in chain if parent[k] < 0], dtype=np.intp)
        self._chain_root_nb = np.array([neighbours[k] for k in self._chain_roots], dtype=np.intp).reshape(-1, 2)
        self._levels: list[_Level] = []
        for d in sorted({int(depth[k]) for k in chain if parent[k] >= 0}):
            vs = [k for k in chain if parent[k] >= 0 and depth[k] == d]
            ps = [int(parent[k]) for k in vs]
            cs = [int(children[k][0]) for k in vs]
            transport = [degree[p] == 2 and parent[p] >= 0 for p in ps]
            self._levels.append(_Level(np.array(vs), np.array(ps), np.array(cs), np.array(transport)[:, None]))

    def _references(self, neighbours: list[list[int]], children: list) -> None:
        """The reference neighbour of each framed joint (two or more neighbours): its parent if
        framed, else its first framed child; and the leaves' one neighbour."""
        parent, degree = self.parent, self.degree
        nv = len(self.joints)
        framed = degree >= 2
        ref = np.full(nv, -1, dtype=np.intp)
        for j in range(nv):
            if not framed[j]:
                continue
            if parent[j] >= 0 and framed[parent[j]]:
                ref[j] = parent[j]
            else:
                ref[j] = next((int(c) for c in children[j] if framed[c]), -1)
        self._framed = np.flatnonzero(framed)
        self._coef = np.flatnonzero(ref >= 0)
        self._coef_ref = ref[self._coef]
        self._ref = ref
        self._leaves = np.flatnonzero(degree == 1)
        self._leaf_nb = np.array([neighbours[k][0] for k in self._leaves], dtype=np.intp)

    def _build_tables(self) -> None:
        """Index tables for :meth:`_frames`: every edge direction it needs is gathered,
        differenced and normalised in one go, and chain joints are sorted by depth."""
        edges: dict[tuple[int, int], int] = {}

        def edge(a: SupportsInt, b: SupportsInt) -> int:
            return edges.setdefault((int(a), int(b)), len(edges))

        nv = len(self.joints)
        # each joint's incoming bone; the root has none and borrows its first child's (only ever a fallback)
        first_child = {int(self.parent[k]): k for k in range(nv - 1, 0, -1)}
        self._bone_e = np.array(
            [edge(self.parent[k], k) if self.parent[k] >= 0 else edge(k, first_child.get(k, k)) for k in range(nv)]
        )
        owner = self._branch[self._fan_owner] if len(self._branch) else np.zeros(0, dtype=np.intp)
        self._fan_ea = np.array([edge(o, a) for o, a in zip(owner, self._fan_a)], dtype=np.intp)
        self._fan_eb = np.array([edge(o, b) for o, b in zip(owner, self._fan_b)], dtype=np.intp)
        self._root_ea = np.array(
            [edge(v, nb[0]) for v, nb in zip(self._chain_roots, self._chain_root_nb)], dtype=np.intp
        )
        self._root_eb = np.array(
            [edge(v, nb[1]) for v, nb in zip(self._chain_roots, self._chain_root_nb)], dtype=np.intp
        )
        # chain joints in depth order; each level is a contiguous slice
        order = [lv for lv in self._levels]
        cv = np.concatenate([lv.v for lv in order]) if order else np.zeros(0, dtype=np.intp)
        self._chain_v = cv
        self._chain_p = np.concatenate([lv.p for lv in order]) if order else cv
        self._chain_in = self._bone_e[cv] if len(cv) else cv
        self._chain_out = np.array([edge(v, c) for lv in order for v, c in zip(lv.v, lv.c)], dtype=np.intp)
        self._chain_parent_in = self._bone_e[self._chain_p] if len(cv) else cv
        transport = np.concatenate([lv.transport[:, 0] for lv in order]) if order else np.zeros(0, dtype=bool)
        self._chain_transport = transport
        bounds = np.cumsum([0] + [len(lv.v) for lv in order])
        self._slices = [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]
        fr = self._framed
        ref = self._ref[fr]
        self._ref_e = np.array([edge(v, r if r >= 0 else v) for v, r in zip(fr, ref)], dtype=np.intp)
        self._leaf_e = np.array([edge(nb, v) for v, nb in zip(self._leaves, self._leaf_nb)], dtype=np.intp)
        pairs = np.array(list(edges), dtype=np.intp).reshape(-1, 2)
        self._e_from, self._e_to = pairs[:, 0], pairs[:, 1]
        # fallback direction of a zero-length edge: the rest pose's
        rest = self._rest
        d = rest[self._e_to] - rest[self._e_from]
        n = np.linalg.norm(d, axis=1, keepdims=True)
        d = np.where(n > EPS, d / np.where(n > EPS, n, 1.0), np.array([0.0, 1.0, 0.0]))
        self._e_fallback = d.T[:, :, None]  # (3, E, 1)

    @property
    def n_features(self) -> int:
        return 9 * len(self._coef) + 3 * len(self._leaves) + (3 * len(self._coef) if self.edges else 0)

    def _rest_positions(self) -> NDArray:
        """Rest-pose (zero rotation) positions of the feature joints, (V, 3)."""
        s = self.skeleton
        pos = np.zeros((s.n_joints, 3))
        for j in range(1, s.n_joints):
            pos[j] = pos[s.parents[j]] + s.offsets[j]
        return pos[self.joints]

    @staticmethod
    def _angular_order(rest: NDArray, k: int, ring: list[int]) -> list[int]:
        """Neighbours sorted by angle around the joint in the rest pose's best-fit plane."""
        e = rest[ring] - rest[k]
        e = e / np.maximum(np.linalg.norm(e, axis=1, keepdims=True), EPS)
        _, s, vt = np.linalg.svd(e)  # best-fit plane through the joint
        if len(s) < 2 or s[1] < 1e-6:
            return ring  # collinear rest pose: keep the file's order
        u, w = vt[0], vt[1]
        angle = np.arctan2(e @ w, e @ u)
        start = int(np.argmin(angle))
        order = list(np.argsort(angle))
        order = order[order.index(start) :] + order[: order.index(start)]
        return [ring[i] for i in order]

    def _vertices(self, positions: NDArray) -> NDArray:
        """Feature-joint positions, component-major (3, V, T)."""
        positions = np.asarray(positions, dtype=np.float64)
        if positions.ndim == 2:
            positions = positions[None]
        return np.ascontiguousarray(positions[:, self.joints].transpose(2, 1, 0))

    def _frames(self, x: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """``b1``, ``b2``, ``N`` (each (3, V, T)) of all feature joints (zero for leaves),
        and the unit edge directions ``U`` (3, E, T)."""
        _, nv, t = x.shape
        U = unit(x[:, self._e_to] - x[:, self._e_from], self._e_fallback)
        N = np.zeros((3, nv, t))
        if len(self._branch):
            pairs = cross(U[:, self._fan_ea], U[:, self._fan_eb])
            fan = np.zeros((3, len(self._branch), t))
            for rows, cols in self._fan_steps:  # each joint's pairs added in order, frame by frame alike
                fan[:, rows] += pairs[:, cols]
            N[:, self._branch] = unit(fan, lambda: perpendicular(U[:, self._bone_e[self._branch]]))
        if len(self._chain_roots):
            a = U[:, self._root_ea]
            N[:, self._chain_roots] = unit(cross(a, U[:, self._root_eb]), lambda: perpendicular(a))
        if len(self._chain_v):
            a = U[:, self._chain_in]  # incoming bone of every chain joint
            n = cross(a, U[:, self._chain_out])  # bend normals, all at once
            size = np.sqrt(dot(n, n))
            ap = U[:, self._chain_parent_in]  # the parent's incoming bone, for the transport
            # the linear map that carries the parent's normal to each joint, built for all joints at
            # once: the smallest rotation from the parent's bone to this one (c I + [w]x + w w^T / (1 + c)),
            # or, below a branching joint, the projection off this bone (I - a a^T)
            c = dot(ap, a)
            w = cross(ap, a)
            k = 1.0 / np.maximum(1.0 + c, 1e-9)
            eye = np.eye(3)[:, :, None, None]
            rot = c * eye + w[:, None] * w[None] * k
            rot[1, 0] += w[2]
            rot[0, 1] -= w[2]
            rot[0, 2] += w[1]
            rot[2, 0] -= w[1]
            rot[2, 1] += w[0]
            rot[1, 2] -= w[0]
            proj = eye - a[:, None] * a[None]
            carry = np.where(self._chain_transport[:, None], rot, proj)  # (3, 3, C, T)
            reach = self.blend + size
            for sl in self._slices:  # one step per depth: a joint needs its parent's normal first
                ai = a[:, sl]
                m = unit(apply(carry[:, :, sl], N[:, self._chain_p[sl]]), lambda: perpendicular(ai))
                ni = n[:, sl]
                if self.blend > 0:
                    N[:, self._chain_v[sl]] = unit(ni + reach[sl] * m, m)
                else:  # the plain bend normal, for comparison: flips through straight
                    N[:, self._chain_v[sl]] = unit(ni, m)

        b1 = np.zeros((3, nv, t))
        b2 = np.zeros((3, nv, t))
        fr = self._framed
        if len(fr):
            normal = N[:, fr]
            e = U[:, self._ref_e]
            u = unit(e - dot(e, normal) * normal, lambda: perpendicular(normal))
            b1[:, fr] = u
            b2[:, fr] = cross(normal, u)
        return b1, b2, N, U

    def frames(self, positions: NDArray) -> NDArray:
        """Local frames ``F = [b1, b2, N]`` (T, V, 3, 3), columns, of all
        feature joints (zero for leaves, which have none)."""
        b1, b2, N, _ = self._frames(self._vertices(positions))
        return np.stack([b1, b2, N], axis=-1).transpose(2, 1, 0, 3)  # (3, V, T, 3) -> (T, V, 3, 3)

    def frame_tables(self) -> tuple:
        """The index tables :func:`stream.features.lri_frame.features_many` computes frames from:
        the edges and fans, the chains (with their transport flags and depth bounds), the frames'
        references and the leaves."""
        slices = self._slices
        bounds = [sl.start for sl in slices] + [slices[-1].stop] if slices else [0]
        fallback = np.ascontiguousarray(self._e_fallback[:, :, 0].T)  # (E, 3)
        edges = (*_ints((self._e_from, self._e_to)), fallback)
        edges += tuple(_ints((self._bone_e, self._branch, self._fan_owner, self._fan_ea, self._fan_eb)))
        chains = _ints(
            (self._chain_roots, self._root_ea, self._root_eb, self._chain_v, self._chain_p, self._chain_in)
            + (self._chain_out, self._chain_parent_in)
        )
        chains += [np.ascontiguousarray(self._chain_transport, dtype=np.bool_), np.array(bounds, dtype=np.intp)]
        refs = (self._framed, self._ref_e, self._coef, self._coef_ref, self._leaves, self._leaf_nb, self._leaf_e)
        return edges, tuple(chains), tuple(_ints(refs))

    def __call__(self, positions: NDArray) -> NDArray:
        """LRI features (T, D) of positions (T, J, 3); a lone frame, and with ``compiled`` a block, by
        the compiled loop when numba is there (:mod:`stream.features.lri_frame`: the same bits)."""
        if self._one is not None and np.ndim(positions) == 3 and (self.compiled or len(positions) == 1):
            return lri_frame.features_many(positions, self.joints, self._one, self.blend, self.n_features)
        x = self._vertices(positions)
        b1, b2, N, U = self._frames(x)
        F = np.stack([b1, b2, N])  # (column, component, V, T)
        t = x.shape[2]
        # vec(F_ref^T F_i): entry (r, c) is the dot product of column r of F_ref with column c of F_i
        ref = F[:, :, self._coef_ref]
        parts = [products(ref, F[:, :, self._coef]).transpose(2, 0, 1, 3).reshape(-1, t)]
        if len(self._leaves):
            parts.append(apply(F[:, :, self._leaf_nb], U[:, self._leaf_e]).transpose(1, 0, 2).reshape(-1, t))
        if self.edges:
            rel = x[:, self._coef] - x[:, self._coef_ref]
            parts.append(apply(ref, rel).transpose(1, 0, 2).reshape(-1, t))
        return np.ascontiguousarray(np.concatenate(parts, axis=0).T)


def compile_now() -> None:
    """Compile (or load from numba's cache) the frames' loop now, on a seven-joint skeleton
    with a branch, chains and leaves, so that a live stream's first frame does not wait for it;
    nothing without numba."""
    if not lri_frame.AVAILABLE:
        return
    parents = np.array([-1, 0, 1, 0, 3, 0, 5])
    offsets = np.array([[0, 0, 0], [0, 10, 0], [0, 10, 1], [5, -1, 0], [0, -10, 1], [-5, -1, 0], [0, -10, 1]], float)
    rot = ("Zrotation", "Xrotation", "Yrotation")
    channels = (("Xposition", "Yposition", "Zposition", *rot),) + (rot,) * 6
    skeleton = Skeleton(tuple("abcdefg"), parents, offsets, channels, np.zeros(7, dtype=bool))
    rest = np.zeros((7, 3))
    for j in range(1, 7):
        rest[j] = rest[parents[j]] + offsets[j]
    LRI(skeleton)(rest[None])  # a lone frame takes the loop blocks take
