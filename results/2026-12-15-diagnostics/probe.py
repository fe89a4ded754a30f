import sys, time, json, numpy as np, torch
sys.path.insert(0, "/work/main")
torch.set_num_threads(1)
from vggtdp.config import load_params
from vggtdp.encoders.tokens import build_frozen_encoder
from vggtdp.evaluation import diagnostics as D
task = sys.argv[1]; n = int(sys.argv[2]); n_train = int(0.75 * n)
params = load_params("/work/main/params.yaml"); e = params.encoder
t0 = time.time()
try:
    ff = dict(np.load(f"/tmp/s7/ff_{task}.npz"))
except FileNotFoundError:
    ff = D.first_frames(task, params.env, list(range(300000, 300000 + n)), params.point_cloud, progress=False)
    np.savez(f"/tmp/s7/ff_{task}.npz", **ff)
targets = D.episode_targets(ff["state"])
out = {}
for name, ckpt in [("pretrained", "/work/main/" + e.checkpoint), ("random", None)]:
    enc = build_frozen_encoder(e.arch, ckpt, e.seed, image_size=e.image_size, dtype=e.dtype)
    with torch.no_grad():
        tok = torch.cat([enc(torch.from_numpy(ff["rgb"][i:i+32])) for i in range(0, n, 32)]).half().numpy()
    np.save(f"/tmp/s7/tok_{name}_{task}.npy", tok)
    out[f"ridge_tokens_{name}"] = D.ridge_r2(D.token_ridge_features(tok), targets, n_train)
    print(name, "ridge", out[f"ridge_tokens_{name}"], time.time() - t0, flush=True)
    for steps in ((300,) if name == "pretrained" else ()):
        out[f"projector{steps}_tokens_{name}"] = D.projector_r2(tok, targets, n_train, steps=steps)
        print(name, "projector", steps, out[f"projector{steps}_tokens_{name}"], time.time() - t0, flush=True)
out["ridge_pixels"] = D.pixel_ridge_r2(ff["rgb"], targets, n_train)
print("pixels", out["ridge_pixels"], flush=True)
json.dump(out, open(f"/tmp/s7/probe_{task}.json", "w"), indent=1)
