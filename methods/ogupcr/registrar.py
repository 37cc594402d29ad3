"""The ``og-upcr`` registrar: descriptors → Lowe matches → RO → GL (SC²) → GRPA (docs/algorithms.md §6).

Each stage lives in its own module; this one wires them, holds the parameters (all lengths in metres) and
the three ablation switches of the seed's Table 3, and expresses the camera-frame estimate in the pair's
cloud coordinates.
"""

from __future__ import annotations

import math
import textwrap
import time
from typing import Any, ClassVar

import numpy as np
import torch

from regbench.errors import ConfigError, InvalidInputError
from regbench.methods._gs.refine import refine_pose
from regbench.methods._open3d import colored_icp, to_o3d
from regbench.methods._torch import TorchDevice, device_type, require_available
from regbench.methods.ogupcr.descriptors import COLOR_NORMALIZE, COLOR_SPACES, pixel_descriptors
from regbench.methods.ogupcr.learned import VERSUS_POINTMBF, LearnedBackbone, learned_presets
from regbench.methods.ogupcr.matching import LOWE_MODES, top_k_both_ways
from regbench.methods.ogupcr.overlap import OVERLAP_SIDES, RO_MODES, random_overlap
from regbench.methods.ogupcr.procrustes import randomized_procrustes
from regbench.methods.ogupcr.sc2 import sc2_register
from regbench.registrar import Preset, Registrar, RegistrarInfo, ValueSpec, require_positive
from regbench.rgbd import RGBDFrame
from regbench.types import PointCloud, Result

SEED_CONFIDENCES = ("weights", "eigenvector")
#: GRPA's acceptance rule (docs/algorithms.md §6.5): chosen on rgbd-rooms seed 40, checked on the real frames.
GRPA_MAX_LOSS = 0.6
GRPA_MIN_INLIERS = 0.5
GRPA_MIN_COVERAGE = 0.05
#: A final geometric refinement on the full-resolution clouds after GRPA (``final_icp``).
FINAL_ICP = (None, "color")
#: The coloured-ICP schedule of ``final_icp = "color"``: icp-color's levels (4, 2, 1) × the voxel.
FINAL_ICP_LEVELS = (4.0, 2.0, 1.0)
FINAL_ICP_ITERATIONS = (50, 30, 14)


def _switches(ro: bool, gl: bool, grpa: bool) -> dict[str, bool]:
    return {"ro": ro, "gl": gl, "grpa": grpa}


class OGUPCR(LearnedBackbone, TorchDevice, Registrar):
    """OG-UPCR (ICCV 2025) on two RGB-D frames; by default with **hand-crafted** descriptors (FPFH + colour
    histogram, ``descriptors = "handcrafted"``), with ``@learned*`` on regbench's learned backbone (below).

    The default replaces the paper's learned PointMBF backbone by training-free FPFH ‖ colour descriptors, so
    it measures the seed's correspondence and refinement stages, not its learned features. At registration
    "GRPA off" means no test-time refinement (the point renderer matters only to the training loss).

    Args:
        ro, gl, grpa: the ablation switches — random overlap re-weighting, SC² global-to-local inlier
            detection (off: UR&R's randomized weighted Procrustes), Gaussian-rendering pose refinement.
        image_size: frames are resized to this square size (K rescaled) first; ``None`` keeps them.
        voxel_size: descriptor length unit v (m); normals over ``normal_factor·v``, FPFH and colour
            histograms over ``feature_factor·v`` (≤ ``feature_max_nn`` neighbours).
        color_weight, color_space, color_bins: λ_c, ``lab`` | ``hsv``, bins per channel.
        color_normalize: ``local`` (channels standardised per neighbourhood, so a view's gain and bias
            barely move its histograms; docs/algorithms.md §6.2), ``image`` (per image) or ``raw`` (the
            raw colour space, as first written).
        lowe: ratio distance, ``cosine`` (the code) or ``euclidean`` (the paper).
        num_corres: k, matches kept per direction (2k in all; capped at the valid pixels).
        num_final: k_f; the 2k_f highest weights after RO form C_f.
        ro_subsets, ro_ratio: N subsets of ⌊ratio · 2k⌋ correspondences (with replacement).
        overlap_tau: τ (m) of the overlap estimate; overlap_side: ``source`` | ``target`` | ``symmetric``.
        overlap_thr: O_thr; ``None`` uses the median of the N overlaps. ro_reward: w_r (w_p = 1/w_r).
        ro_mode: ``parallel`` (the code) or ``sequential``.
        gl_distance: d_thr (m) of the pair compatibility; nms_radius: seed NMS radius (m).
        seed_ratio: at most this share of C_f become seeds; seed_confidence: ``weights`` | ``eigenvector``.
        k1, k2: consensus sizes; inlier_tau: τ_in (m); gl_refine_iterations: post-refinement rounds.
        procrustes_subsets, procrustes_ratio: the GL-off fitting (UR&R test mode: 100 subsets of 5 %).
        grpa_iterations, grpa_lr_rot, grpa_lr_trans, grpa_lr_photo: Adam on the pose twist and (α, β).
        grpa_size: render GRPA at this square size (K rescaled; the pose does not depend on it) instead
            of ``image_size``: the rasteriser's cost grows with the pixel count. ``None``: the same size.
            64 by default: on the SUN3D pairs of ``bench/ogupcr.py`` it refines as far as 128 px does, at
            about a fifth of the time (docs/algorithms.md §6.5).
        grpa_max_loss, grpa_min_inliers, grpa_min_coverage: GRPA's acceptance rule (docs/algorithms.md §6.5,
            chosen on ``rgbd-rooms`` seed 40): the refined pose is kept only when its final rendering loss
            L_gs is below the initial one and at most ``grpa_max_loss``, at least ``grpa_min_inliers`` of
            the pixels the views cover of each other agree in depth (within 3 cm + 3 %), and they cover at
            least ``grpa_min_coverage`` of each other's valid pixels. Otherwise the pre-GRPA pose is
            returned, ``converged`` is False and ``grpa_verdict`` names the failed check. ``None`` skips
            a bound.
        final_icp: ``None`` (default) or ``color``: after GRPA, refine with multi-scale coloured ICP
            (Park et al. 2017, Open3D; the clouds as given, at full resolution, with colours) at levels
            4, 2 and 1 × ``final_icp_voxel`` (m); ``converged`` then also needs every level to converge.
        device: ``cpu`` | ``cuda[:N]``; ``None`` uses the device given to :meth:`setup`.
        descriptors: ``handcrafted`` (FPFH ‖ colour, the default) or ``learned`` (the network below).
        network: the learned backbone's variant, ``urr`` | ``fusion-lite`` | ``urr-rgb``.
        weights: ``default`` (the checkpoint regbench ships, ``methods/weights/og-upcr.pt``), ``random``
            (seeded random init, ``weights_seed``: the @learned-random control) or the path of a
            ``regbench train og-upcr`` checkpoint. Read only with ``descriptors = "learned"``.
        train_renderer, train_corres: training only: the loss's renderer (``None``: GRPA's Gaussian
            rasteriser when ``grpa``, else the point renderer) and its matches per direction (UR&R's 200).
        train_objective: training only: ``distill`` (the default: dense InfoNCE on pixel pairs from the
            training-free og-upcr's accepted poses; no ground truth), ``render`` (the seed's unsupervised
            rendering loss alone) or ``render+distill`` (their sum); docs/algorithms.md §6.10.
    """

    name: ClassVar[str] = "og-upcr"
    info: ClassVar[RegistrarInfo] = RegistrarInfo(
        kind="global",
        needs_init=False,
        uses_colors=True,
        needs_rgbd=True,
        deterministic=True,
        devices=("cpu", "cuda"),
        # With GRPA on: the refinement's confidence, for the tables (docs/algorithms.md §6.5).
        values=(
            ValueSpec(
                "grpa_loss", "1", "lower", "GRPA's final rendering loss L_gs (masked L1, colour + depth)"
            ),
            ValueSpec("grpa_accepted", "1", "higher", "1 when GRPA's acceptance rule kept the refined pose"),
        ),
    )
    length_params: ClassVar[tuple[str, ...]] = (
        "voxel_size",
        "overlap_tau",
        "gl_distance",
        "nms_radius",
        "inlier_tau",
        "final_icp_voxel",
    )
    presets: ClassVar[dict[str, Preset]] = {
        "baseline": Preset(
            _switches(False, False, False),
            doc="Table 3 row 1: RO, GL, GRPA off — PointMBF-style randomized weighted Procrustes",
        ),
        "grpa": Preset(_switches(False, False, True), doc="Table 3 row 2: GRPA only"),
        "ocid": Preset(_switches(True, True, False), doc="Table 3 row 3: RO + GL (complete OCID), no GRPA"),
        "gl": Preset(_switches(False, True, False), doc="Table 3 row 4: GL only"),
        "ro": Preset(_switches(True, False, False), doc="Table 3 row 5: RO only"),
        "full": Preset(_switches(True, True, True), doc="Table 3 row 6: RO + GL + GRPA (the defaults)"),
        "icp-color": Preset(
            {"final_icp": "color"},
            doc="the defaults, then coloured ICP (8/4/2 cm levels) on the full-resolution clouds",
        ),
        "code": Preset(
            {"overlap_tau": 0.0375, "overlap_side": "target"},
            doc="the released code's values where they differ from the paper: τ 3.75 cm, target-side overlap",
        ),
    }

    def __init__(
        self,
        *,
        ro: bool = True,
        gl: bool = True,
        grpa: bool = True,
        image_size: int | None = 128,
        voxel_size: float = 0.025,
        normal_factor: float = 2.0,
        normal_max_nn: int = 30,
        feature_factor: float = 5.0,
        feature_max_nn: int = 100,
        color_weight: float = 1.0,
        color_space: str = "lab",
        color_bins: int = 8,
        color_normalize: str = "local",
        lowe: str = "cosine",
        num_corres: int = 2500,
        num_final: int = 200,
        ro_subsets: int = 10,
        ro_ratio: float = 0.2,
        overlap_tau: float = 0.05,
        overlap_side: str = "source",
        overlap_thr: float | None = 0.1,
        ro_reward: float = 2.0,
        ro_mode: str = "parallel",
        gl_distance: float = 0.10,
        nms_radius: float = 0.10,
        seed_ratio: float = 0.2,
        seed_confidence: str = "weights",
        k1: int = 30,
        k2: int = 20,
        inlier_tau: float = 0.10,
        gl_refine_iterations: int = 20,
        procrustes_subsets: int = 100,
        procrustes_ratio: float = 0.05,
        grpa_iterations: int = 25,
        grpa_lr_rot: float = 1e-3,
        grpa_lr_trans: float = 2e-3,
        grpa_lr_photo: float = 1e-2,
        grpa_size: int | None = 64,
        grpa_max_loss: float | None = GRPA_MAX_LOSS,
        grpa_min_inliers: float | None = GRPA_MIN_INLIERS,
        grpa_min_coverage: float | None = GRPA_MIN_COVERAGE,
        final_icp: str | None = None,
        final_icp_voxel: float = 0.02,
        device: str | None = None,
        descriptors: str = "handcrafted",
        network: str = "urr",
        weights: str = "default",
        weights_seed: int = 0,
        train_renderer: str | None = None,
        train_corres: int = 200,
        train_objective: str = "distill",
    ) -> None:
        self.ro = ro
        self.gl = gl
        self.grpa = grpa
        self.image_size = image_size
        self.voxel_size = voxel_size
        self.normal_factor = normal_factor
        self.normal_max_nn = normal_max_nn
        self.feature_factor = feature_factor
        self.feature_max_nn = feature_max_nn
        self.color_weight = color_weight
        self.color_space = color_space
        self.color_bins = color_bins
        self.color_normalize = color_normalize
        self.lowe = lowe
        self.num_corres = num_corres
        self.num_final = num_final
        self.ro_subsets = ro_subsets
        self.ro_ratio = ro_ratio
        self.overlap_tau = overlap_tau
        self.overlap_side = overlap_side
        self.overlap_thr = overlap_thr
        self.ro_reward = ro_reward
        self.ro_mode = ro_mode
        self.gl_distance = gl_distance
        self.nms_radius = nms_radius
        self.seed_ratio = seed_ratio
        self.seed_confidence = seed_confidence
        self.k1 = k1
        self.k2 = k2
        self.inlier_tau = inlier_tau
        self.gl_refine_iterations = gl_refine_iterations
        self.procrustes_subsets = procrustes_subsets
        self.procrustes_ratio = procrustes_ratio
        self.grpa_iterations = grpa_iterations
        self.grpa_lr_rot = grpa_lr_rot
        self.grpa_lr_trans = grpa_lr_trans
        self.grpa_lr_photo = grpa_lr_photo
        self.grpa_size = grpa_size
        self.grpa_max_loss = grpa_max_loss
        self.grpa_min_inliers = grpa_min_inliers
        self.grpa_min_coverage = grpa_min_coverage
        self.final_icp = final_icp
        self.final_icp_voxel = final_icp_voxel
        self.device = device
        self.descriptors = descriptors
        self.network = network
        self.weights = weights
        self.weights_seed = weights_seed
        self.train_renderer = train_renderer
        self.train_corres = train_corres
        self.train_objective = train_objective

    # -- parameters -------------------------------------------------------------------------------------

    def check_params(self) -> None:
        for name in ("ro", "gl", "grpa"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"parameter {name}: expected true or false, got {getattr(self, name)!r}")
        require_positive(self.image_size, "image_size", allow_none=True, integer=True)
        require_positive(self.grpa_size, "grpa_size", allow_none=True, integer=True)
        positive = (
            "voxel_size normal_factor feature_factor overlap_tau gl_distance nms_radius inlier_tau "
            "final_icp_voxel "
            "grpa_lr_rot grpa_lr_trans grpa_lr_photo"
        )
        for name in positive.split():
            require_positive(getattr(self, name), name)
            if not math.isfinite(getattr(self, name)):
                raise ConfigError(f"parameter {name}: expected a finite number, got {getattr(self, name)!r}")
        counts = "normal_max_nn feature_max_nn color_bins num_corres num_final ro_subsets k1 k2"
        for name in (*counts.split(), "procrustes_subsets"):
            require_positive(getattr(self, name), name, integer=True)
        if self.grpa_max_loss is not None:
            require_positive(self.grpa_max_loss, "grpa_max_loss")
        for name in ("grpa_min_inliers", "grpa_min_coverage"):
            value = getattr(self, name)
            if value is not None and (
                isinstance(value, bool) or not isinstance(value, int | float) or not 0.0 <= value <= 1.0
            ):
                raise ConfigError(f"parameter {name}: expected a fraction in [0, 1] or None, got {value!r}")
        for name in ("ro_ratio", "seed_ratio", "procrustes_ratio"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not 0.0 < value <= 1.0:
                raise ConfigError(f"parameter {name}: expected a fraction in (0, 1], got {value!r}")
        if self.overlap_thr is not None and (
            isinstance(self.overlap_thr, bool)
            or not isinstance(self.overlap_thr, int | float)
            or not 0.0 <= self.overlap_thr <= 1.0
        ):
            raise ConfigError(
                "parameter overlap_thr: expected a fraction in [0, 1] or None (median), "
                f"got {self.overlap_thr!r}"
            )
        if (
            isinstance(self.ro_reward, bool)
            or not isinstance(self.ro_reward, int | float)
            or self.ro_reward < 1
        ):
            raise ConfigError(f"parameter ro_reward: expected a number ≥ 1, got {self.ro_reward!r}")
        if (
            isinstance(self.color_weight, bool)
            or not isinstance(self.color_weight, int | float)
            or not (self.color_weight >= 0 and math.isfinite(self.color_weight))
        ):
            raise ConfigError(f"parameter color_weight: expected a number ≥ 0, got {self.color_weight!r}")
        for name in ("gl_refine_iterations", "grpa_iterations"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ConfigError(f"parameter {name}: expected an integer ≥ 0, got {value!r}")
        choices = {
            "color_space": COLOR_SPACES,
            "color_normalize": COLOR_NORMALIZE,
            "lowe": LOWE_MODES,
            "overlap_side": OVERLAP_SIDES,
            "ro_mode": RO_MODES,
            "seed_confidence": SEED_CONFIDENCES,
        }
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ConfigError(
                    f"parameter {name}: expected one of {', '.join(allowed)}, got {getattr(self, name)!r}"
                )
        if self.final_icp not in FINAL_ICP:
            raise ConfigError(f"parameter final_icp: expected none or color, got {self.final_icp!r}")
        if self.k2 > self.k1:
            raise ConfigError(f"parameter k2: must not exceed k1 = {self.k1}, got {self.k2!r}")
        if self.device is not None:
            device_type(self.device)
        self.check_backbone_params()

    def setup(self, device: str = "cpu") -> None:
        """Remember ``device`` for runs with ``device=None``; fail early if it is not available. The
        learned backbone loads its weights here."""
        self._use_setup_device(device)
        if self.descriptors == "learned":
            self.load_backbone()

    # -- registration -----------------------------------------------------------------------------------

    def register(
        self, source: PointCloud, target: PointCloud, *, init: np.ndarray, rng: np.random.Generator
    ) -> Result:
        """Not available: OG-UPCR works on pixel-aligned RGB-D frames, which clouds alone do not carry."""
        raise InvalidInputError(
            "og-upcr needs the pair's RGB-D frames (pixel-aligned depth and colour); it has clouds only",
            hint="use an RGB-D dataset, and do not pass --normalize (it drops the frames)",
        )

    def register_rgbd(
        self,
        source: PointCloud,
        target: PointCloud,
        source_frame: RGBDFrame,
        target_frame: RGBDFrame,
        *,
        init: np.ndarray,
        rng: np.random.Generator,
    ) -> Result:
        """Estimate target ← source (4×4, cloud coordinates) from the two frames; ``init`` is not used.

        The clouds are not read: every stage works on the frames' pixel grids. The camera-frame estimate
        T_cam is returned as T_cloud_cam(target) · T_cam · T_cloud_cam(source)⁻¹.
        """
        self.check_params()
        device = self._device()
        require_available(device)
        if self.final_icp is not None:  # before any work: the final stage needs coloured clouds
            for role, cloud in (("source", source), ("target", target)):
                if cloud.colors is None or len(cloud) < 3:
                    raise InvalidInputError(
                        f"{role}: og-upcr's final_icp = {self.final_icp} needs a coloured cloud of 3+ points"
                    )
        src, tgt = self._prepared(source_frame, "source"), self._prepared(target_frame, "target")
        T_cam, diagnostics, times = self.register_frames(src, tgt, rng=rng, device=device)
        T = target_frame.T_cloud_cam @ T_cam @ np.linalg.inv(source_frame.T_cloud_cam)
        diagnostics.update(self.backbone_diagnostics())  # empty for the hand-crafted descriptors
        # With GRPA on, a rejected refinement means the rendering disagrees with the pose: not converged.
        converged = diagnostics["n_final"] >= 3 and bool(diagnostics.get("grpa_accepted", True))
        if self.final_icp == "color":
            clock = time.perf_counter()
            T, icp_converged = self._final_icp(source, target, T, diagnostics)
            converged = converged and icp_converged
            times["icp"] = time.perf_counter() - clock
        values = {}
        if "grpa_loss_final" in diagnostics:  # GRPA ran: its final loss and verdict as table values
            values = {
                "grpa_loss": float(diagnostics["grpa_loss_final"]),
                "grpa_accepted": float(bool(diagnostics["grpa_accepted"])),
            }
        return Result(
            T=T, converged=bool(converged), diagnostics=diagnostics, stage_times=times, values=values
        )

    def _final_icp(
        self, source: PointCloud, target: PointCloud, T: np.ndarray, diag: dict[str, Any]
    ) -> tuple[np.ndarray, bool]:
        """Coloured ICP from ``T`` (4×4, cloud coordinates) on the clouds: (refined T, converged)."""
        out = colored_icp(
            to_o3d(source, with_normals=False, with_colors=True),
            to_o3d(target, with_normals=False, with_colors=True),
            T,
            [f * float(self.final_icp_voxel) for f in FINAL_ICP_LEVELS],
            FINAL_ICP_ITERATIONS,
        )
        diag.update(icp_fitness=out.fitness, icp_inlier_rmse=out.inlier_rmse, icp_levels_run=out.levels_run)
        return out.T, out.converged

    def _prepared(self, frame: RGBDFrame, role: str) -> RGBDFrame:
        if self.image_size is not None and frame.shape != (self.image_size, self.image_size):
            frame = frame.resized(int(self.image_size))
        n_valid = int(frame.valid.sum())
        if n_valid < 10:
            raise InvalidInputError(f"{role} frame {frame.frame_id}: only {n_valid} pixels have depth")
        return frame

    def _descriptors(self, frame: RGBDFrame) -> np.ndarray:
        if self.descriptors == "learned":
            return self.learned_descriptors(frame)
        return pixel_descriptors(
            frame.camera_points(),
            frame.color.reshape(-1, 3),
            frame.valid.reshape(-1),
            voxel=float(self.voxel_size),
            normal_factor=float(self.normal_factor),
            normal_max_nn=int(self.normal_max_nn),
            feature_factor=float(self.feature_factor),
            feature_max_nn=int(self.feature_max_nn),
            color_weight=float(self.color_weight),
            color_space=self.color_space,
            bins=int(self.color_bins),
            color_normalize=self.color_normalize,
            workers=torch.get_num_threads(),  # the run's --threads, as torch and Open3D have it
        )

    def register_frames(
        self, src: RGBDFrame, tgt: RGBDFrame, *, rng: np.random.Generator, device: torch.device
    ) -> tuple[np.ndarray, dict[str, Any], dict[str, float]]:
        """The pipeline on two frames in camera coordinates: (T_cam target-camera ← source-camera,
        diagnostics, stage seconds). Frames are used at their own size."""
        times: dict[str, float] = {}
        diag: dict[str, Any] = {}
        clock = time.perf_counter()

        def lap(stage: str) -> None:
            nonlocal clock
            now = time.perf_counter()
            times[stage] = now - clock
            clock = now

        fp = torch.from_numpy(self._descriptors(src)).to(device)
        fq = torch.from_numpy(self._descriptors(tgt)).to(device)
        lap("descriptors")

        vp = torch.from_numpy(src.valid.reshape(-1)).to(device)
        vq = torch.from_numpy(tgt.valid.reshape(-1)).to(device)
        corr = top_k_both_ways(fp, fq, vp, vq, int(self.num_corres), self.lowe)
        pts_p = torch.from_numpy(src.camera_points()).to(device)
        pts_q = torch.from_numpy(tgt.camera_points()).to(device)
        p, q, w = pts_p[corr.src], pts_q[corr.tgt], corr.weight.to(torch.float64)
        diag["n_initial"] = len(corr)
        lap("matching")

        if self.ro:
            ro = random_overlap(
                p,
                q,
                w,
                src.camera_points()[src.valid.reshape(-1)],
                tgt.camera_points()[tgt.valid.reshape(-1)],
                rng,
                n_subsets=int(self.ro_subsets),
                ratio=float(self.ro_ratio),
                tau=float(self.overlap_tau),
                threshold=None if self.overlap_thr is None else float(self.overlap_thr),
                reward=float(self.ro_reward),
                side=self.overlap_side,
                mode=self.ro_mode,
            )
            w = ro.weights
            diag["ro_overlap"] = ro.consensus_overlap
            diag["ro_overlap_best_subset"] = ro.best_overlap
            diag["ro_n_accepted"] = int(ro.accepted.sum())
        keep = torch.topk(w, k=min(2 * int(self.num_final), len(corr))).indices
        p_f, q_f, w_f = p[keep], q[keep], w[keep]
        diag["n_final"] = int(keep.numel())
        lap("ro")

        if self.gl:
            gl = sc2_register(
                p_f,
                q_f,
                w_f,
                d_thr=float(self.gl_distance),
                nms_radius=float(self.nms_radius),
                seed_ratio=float(self.seed_ratio),
                seed_confidence=self.seed_confidence,
                k1=int(self.k1),
                k2=int(self.k2),
                inlier_tau=float(self.inlier_tau),
                refine_iterations=int(self.gl_refine_iterations),
            )
            T0 = gl.T
            diag.update(
                gl_n_seeds=gl.n_seeds, gl_n_inliers=gl.n_inliers, gl_refine_iterations=gl.refine_iterations
            )
        else:
            T0, best, _ = randomized_procrustes(
                p_f, q_f, w_f, rng, int(self.procrustes_subsets), float(self.procrustes_ratio)
            )
            diag["procrustes_best_subset"] = best
        lap("gl")

        T_cam = T0.detach().cpu().numpy().astype(np.float64)
        if self.grpa:
            size = self.grpa_size
            if size is not None and src.shape != (size, size):
                src = src.resized(int(size))
            if size is not None and tgt.shape != (size, size):
                tgt = tgt.resized(int(size))
            as_t = lambda a: torch.tensor(np.array(a), dtype=torch.float32, device=device)  # noqa: E731
            refined = refine_pose(
                as_t(src.color),
                as_t(src.depth),
                as_t(tgt.color),
                as_t(tgt.depth),
                as_t(src.K),
                T0,
                K_q=as_t(tgt.K),
                iterations=int(self.grpa_iterations),
                lr_rot=float(self.grpa_lr_rot),
                lr_trans=float(self.grpa_lr_trans),
                lr_photo=float(self.grpa_lr_photo),
                max_loss=_optional_float(self.grpa_max_loss),
                min_inliers=_optional_float(self.grpa_min_inliers),
                min_coverage=_optional_float(self.grpa_min_coverage),
            )
            T_cam = refined.T.detach().cpu().numpy().astype(np.float64)
            diag.update(
                grpa_accepted=bool(refined.accepted),
                grpa_verdict=refined.verdict,
                # Which stage's pose this is: GRPA's, or (rejected) the pose GRPA started from.
                pose_from="grpa" if refined.accepted else ("gl" if self.gl else "procrustes"),
                grpa_loss_initial=float(refined.losses[0]),
                grpa_loss_final=float(refined.losses[-1]),
                grpa_coverage=float(refined.coverage_final),
                grpa_inliers=float(refined.inliers_final),
                grpa_iterations=int(refined.iterations),
            )
        lap("grpa")
        return T_cam, diag, times


def _optional_float(value: float | None) -> float | None:
    return None if value is None else float(value)


# The learned backbone: its presets (Table 3 on it, its random control) and what differs from PointMBF.
OGUPCR.presets = {**OGUPCR.presets, **learned_presets(OGUPCR.presets)}
OGUPCR.__doc__ = f"{OGUPCR.__doc__}\n{textwrap.indent(VERSUS_POINTMBF, '    ')}\n"
