# baselines (bimanual / Uni2Bim / left / right) at 0.2 m, default protocol then noslip 10 on the same grasps (work files)
import sys, time
from dataclasses import replace
from bimanwarp import experiments as ex
from bimanwarp.config import DEFAULT_VALIDATION as V
names, out, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
ex.set_reporter(lambda m: print(f"{time.strftime('%H:%M:%S')} {m}", flush=True))
print(ex.run_baselines(f"library:{names}", n, device="cpu", out_dir=out + "/base"), flush=True)
import shutil; shutil.copytree(out + "/base/work", out + "/noslip/work", dirs_exist_ok=True)
print(ex.run_baselines(f"library:{names}", n, device="cpu", out_dir=out + "/noslip", vcfg=replace(V, lift=replace(V.lift, noslip_iterations=10))), flush=True)
