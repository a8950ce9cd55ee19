"""How a reference NeRF's training step scales with the rays it renders: one draw's 768 rays
against four draws' worth through one NeRF (what a batched ensemble's step would cost, roughly)."""
import sys, time
import torch
from soac.calib.config import make_config
from soac.calib.dataset import sample_patches, PatchBatch
from soac.calib.reference_draws import DrawInputs, field_step
from soac.calib.visibility import VisibilityGrid
from soac.log import read_log
from soac.pipeline import calibrator_for

threads = int(sys.argv[2]); torch.set_num_threads(threads)
cal = calibrator_for(read_log(sys.argv[1], time_bound_s=0.0), make_config("cpu", {"device": "cpu"}))
inputs = DrawInputs.of(cal)
fs, cam = inputs.field_setup, inputs.camera
cfg = fs.cfg
for mult in (1, 2, 4):
    torch.manual_seed(0)
    r = fs.make_renderer(); opt = fs.optimizer([r]); grid = VisibilityGrid(cfg.visibility_resolution, fs.device)
    gen = torch.Generator().manual_seed(1)
    def step(s):
        p = sample_patches(cam, cfg.patches_per_camera * mult, cfg.patch_size, gen)
        field_step(fs, r, opt, grid, inputs.poses, cam, p, s)
    for s in range(10): step(s)
    t = time.perf_counter()
    for s in range(10, 50): step(s)
    dt = (time.perf_counter() - t) / 40
    print(f"threads {threads} rays x{mult}: {1e3*dt:.1f} ms/step, {1e3*dt/mult:.1f} ms per draw-step", flush=True)
