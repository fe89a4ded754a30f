"""Train one method variant, then the diagnostics: open loop, condition probe, closed loop from demo seeds."""
import sys, time, json, dataclasses, argparse, numpy as np, torch
sys.path.insert(0, "/work/main")
from vggtdp.config import load_params
from vggtdp.data.demo_store import open_demo_store
from vggtdp.data.sequence import WindowDataset
from vggtdp.policies.methods import METHODS, build_policy
from vggtdp.training.trainer import train_policy
from vggtdp.evaluation import diagnostics as D
from vggtdp.evaluation.evaluate import Evaluator
def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("method"); ap.add_argument("task"); ap.add_argument("--epochs", type=int, default=20)
    ap.add_argument("--set", nargs="*", default=[]); ap.add_argument("--name", default="x")
    ap.add_argument("--threads", type=int, default=2); ap.add_argument("--eval", type=int, default=0)
    ap.add_argument("--demo-eval", type=int, default=10); ap.add_argument("--skip-train", action="store_true")
    a = ap.parse_args()
    params = load_params("/work/main/params.yaml")
    cfgm = params.methods[a.method]; train = dataclasses.replace(params.train, epochs=a.epochs, threads=a.threads)
    for kv in a.set:
        k, v = kv.split("="); sec, key = k.split(".")
        v = json.loads(v)
        if sec == "m": cfgm = dataclasses.replace(cfgm, **{key: v})
        elif sec == "t": train = dataclasses.replace(train, **{key: v})
        elif sec == "p": params.policy = dataclasses.replace(params.policy, **{key: v})
    params.methods[a.method] = cfgm; params.train = train
    P = params.policy; m = METHODS[a.method]
    demos = open_demo_store(f"/work/main/data/demos/{a.task}.zarr")
    tok = f"/work/main/data/tokens/{a.task}.zarr"
    data = WindowDataset(demos, m.obs_keys, horizon=P.horizon, n_obs_steps=P.n_obs_steps, n_action_steps=P.n_action_steps,
                         tokens_path=tok if "tokens" in m.obs_keys else None, cameras=m.cameras(params))
    torch.manual_seed(0)
    policy = build_policy(a.method, params, data)
    out_dir = f"/tmp/s7/runs/{a.name}"
    import shutil
    t0 = time.time()
    r = {"name": a.name, "method": a.method, "task": a.task, "set": a.set}
    if not a.skip_train:
        pass  # resume from a checkpoint of the same settings (the trainer checks its fingerprint)
        res = train_policy(policy, data, train, out_dir, data_identity={}, seed=0, progress=False)
        r.update(steps=res.steps, train_s=round(time.time() - t0), samples_per_s=round(res.samples_per_s), losses=res.final_losses)
    from vggtdp.policies.diffusion import load_policy
    policy = load_policy(f"{out_dir}/policy.pt")
    torch.set_num_threads(a.threads)
    r["open_loop"] = {k: v for k, v in D.open_loop(policy, data, demos.episode_ends).items() if k != "first_actions"}
    # condition probe on the first frames of 200 new episodes
    ff = dict(np.load(f"/tmp/s7/ff_{a.task}.npz")); n = len(ff["state"]); n_train = int(0.75 * n)
    obs = {"proprio": torch.from_numpy(ff["proprio"]), "gripper": torch.from_numpy(ff["gripper"]), "state": torch.from_numpy(ff["state"])}
    cams = list(params.env.cameras)
    if "tokens" in m.obs_keys: obs["tokens"] = torch.from_numpy(np.load(f"/tmp/s7/tok_pretrained_{a.task}.npy"))
    if "rgb" in m.obs_keys: obs["rgb"] = torch.from_numpy(ff["rgb"][:, [cams.index(c) for c in m.cameras(params)]])
    if "point_cloud" in m.obs_keys: obs["point_cloud"] = torch.from_numpy(ff["point_cloud"])
    obs = {k: v for k, v in obs.items() if k in m.obs_keys}
    cond = D.condition_vectors(policy, obs)
    r["condition_probe"] = D.ridge_r2({"cond": cond}, D.episode_targets(ff["state"]), n_train)
    print(json.dumps(r), flush=True)
    ev = Evaluator(params, a.method, a.task, tokens_path=tok if "tokens" in m.obs_keys else None)
    try:
        if a.demo_eval:
            seeds = demos["meta/episode_seeds"][:].tolist()[:a.demo_eval]
            s = ev.evaluate(f"{out_dir}/policy.pt", seeds=seeds); r["demo_seeds"] = f"{sum(e.success for e in s.episodes)}/{len(seeds)}"
        if a.eval:
            s = ev.evaluate(f"{out_dir}/policy.pt", ev.protocol_seeds(a.eval)); r["eval_seeds"] = f"{sum(e.success for e in s.episodes)}/{a.eval}"
    finally:
        ev.close()
    r["total_s"] = round(time.time() - t0)
    print("RESULT", json.dumps(r), flush=True)
    with open("/tmp/s7/results.jsonl", "a") as f: f.write(json.dumps(r) + "\n")


if __name__ == '__main__':
    main()
