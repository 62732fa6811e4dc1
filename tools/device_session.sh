#!/usr/bin/env bash
# One GPU session's work in five back-to-back calls of the device tool (the machine is given back
# 30 s after a call ends). Prepare on the CPU machine first: tools/device_stage.sh. Then:
#   call 1  carry [".devstage/site.part00"] (+ ".devstage/wcache")        tools/device_session.sh call1
#   call 2  carry [".devstage/site.part01", ".whl"]                       tools/device_session.sh call2
#   call wc carry [".devstage/wcache"]   (only if .devstage/wcache exists and call 3's / call v's carry has no room for it; any
#                                         time before call 3)     tools/device_session.sh callwc
#           puts CUDA kernels (MuJoCo-Warp's, Newton's, ours: ~200 s of compilation on a fresh machine) into Warp's cache:
#           those an earlier machine compiled (WCACHE=1 brings them back) or those tools/prewarm_cuda_cache.py compiled for
#           sm_90 on the CPU machine (tools/device_stage.sh PREWARM=1); Warp names each binary by its module's hash, so a
#           stale or missing entry is only compiled as before; their setup unpacks a .devstage/wcache there (carried or left by call wc)
#   call v  carry [".whl2", ".devstage/warp-clang.so.xz", ".devstage/cache", ".devstage/run"] (with .devstage/wcache the
#           carry passes 64 MiB: carry that in call 1, beside site.part00)   tools/device_session.sh callv
#           instead of calls 3-5 when only #4's timing is wanted: setup, kernel cache, bench_validate.py at VB1 / VB2 grasps
#           (VV1 / VV2 variants; default 8,000 then 1,000, the defaults); a short session's whole GPU work in one call after calls 1 and 2
#   call v2 no carry (right after call v, on its machine)                  tools/device_session.sh callv2
#           bench_validate.py at VB3 grasps (default 14,000, one model; VC3: in chunks of that many) with VV3's variants
#           (default: the screen at 5 with and without screen_early_step=80; OUT/v3), the rest of the call
#           (GPU_TESTS=S: tests/gpu first, at most S s, OUT/gt)
#   call 3  carry [".whl2", ".devstage/warp-clang.so.xz", ".devstage/cache", ".devstage/run"]
#                                                                          tools/device_session.sh call3
#           unpack + install; the lift test's contact pipelines timed alone (#4, OUT/v0); then side by side on the one GPU: the dataset (library:DS_OBJECTS x DS_GRASPS,
#           DS_PROCS processes, merged, packed into OUT/ds/dataset.tar.xz), 1,024 demo grasps (OUT/q), and
#           `experiment density` then `baselines` (SWEEP_FIRST / SWEEP_SECOND; library:EXP_OBJECTS x EXP_GRASPS at 0.2 m, OUT/exp*)
#   call 4  no carry                                                       tools/device_session.sh call4
#           (TRAIN=0: only the sweeps, which resume, with tests/gpu beside them; VS4_BATCH=8000: the lift test timed
#           first, alone, at those grasp counts, T_VS4 s, VS4_VARIANTS)
#           call 3's options: VS_FIRST=0 skips its timing; Q_MAX / EXP_MAX cap the quality run / first sweep (200 / 330 s)
#           the dataset's remaining objects (resumes), then train-ddpm (batch 1,024, cosine 1e-3 -> 1e-5 over
#           NSTEPS, the minutes left), twice side by side: model A (defaults) and model B (DDPM_B, default the
#           1,024-wide denoiser; "" = none), and model C, the CVAE baseline (DDPM_C), beside the
#           rest of baselines/density (they resume)
#   call 5  no carry                                                       tools/device_session.sh call5
#           experiment ddpm of both models side by side (held-out objects: default post-process and 4x oversampling, geometric check then E_fc; optional:
#           DDPM_SEEN training objects, DDPM_GUIDE guided), and tests/gpu beside them; then bench_sample.py with model B (OUT/s)
#           and, if time is left, the validation sweep
#           (device_run.sh vsweep's VARIANTS: base / Newton contacts once per control step / every substep / dense Jacobian) alone on the GPU
# Every call stays under the tool's 10 min; results come back under $OUT: bundle.tgz (every file under 4 MB: each part's
# logs.tgz, demo npz, experiment work files), the larger ones apart (model.pt) and session.txt.
set -u
step=${1:?usage: tools/device_session.sh call1|call2|call3|call4|call5|callv|callwc}
t0=$(date +%s)
: "${OUT:=out}"; O=$OUT; mkdir -p "$O"
export PYTHONPATH=/root/site:/root/site2:$PWD WORK=/tmp/bw BIMANWARP_CACHE=/tmp/bw/cache
DS=(DS_OBJECTS=${DS_OBJECTS:-100} DS_GRASPS=${DS_GRASPS:-128} DS_PROCS=${DS_PROCS:-8})
EX=(EXP_OBJECTS=${EXP_OBJECTS:-8} EXP_GRASPS=${EXP_GRASPS:-128})
# the sweeps' order (they resume and share the bimanual grasps): density first, as it needs only those (on 2026-12-21,
# baselines first, density was cut on its last validation)
SW1=${SWEEP_FIRST:-density} SW2=${SWEEP_SECOND:-baselines}
# CALL_S: this call's length when the device time left is below the tool's 600 s (every budget below shrinks by the shortfall)
CALL_S=${CALL_S:-600}
left() { echo $(( $1 - (600 - CALL_S) - ($(date +%s) - t0) )); }
# a fixed budget cut to what the call has left; a job with 30 s or less is skipped (timeout 0 would not stop it)
cap() { l=$(left $1); [ "$l" -lt "$2" ] || l=$2; echo "$l"; }
# #4's screen variants timed by callv / callv2: at 8 and at 6 substeps, each with a companion sized to its re-runs and the one-tile Hessian
S8=screen_substeps=8,screen_capacity=0.06,hessian=one_tile S6=screen_substeps=6,screen_capacity=0.09,hessian=one_tile
# (S5: the screen at 5, its companion at 0.12 of the worlds: the CPU agreement runs of docs/experiments_cpu/screen/)
S5=screen_substeps=5,screen_capacity=0.12,hessian=one_tile
case $step in
  call1) mkdir -p /root/stage && cp .devstage/site.part00 /root/stage/ && ls -la /root/stage ;;
  call2) cp .devstage/site.part01 .whl/*.whl /root/stage/ && ls -la /root/stage ;;
  callv)
    # one call for #4's timing after call 1 and 2: the setup of call 3, the kernel cache an earlier machine compiled
    # (.devstage/wcache, carried), then bench_validate.py at VB1 grasps with VV1's variants and at VB2 with VV2's
    # (OUT/v1, OUT/v2; T_V1 / T_V2 s each, VPROF control steps of kernel profile)
    # carry [".whl2", ".devstage/warp-clang.so.xz", ".devstage/cache", ".devstage/run"] (.devstage/wcache: in call 1)
    bash "$0" setup
    # how many CUDA modules this machine still compiles (the carried cache's misses; tools/prewarm_cuda_cache.py)
    touch /tmp/bw_wc_marker; echo "cubins carried: $(find /root/.cache/warp -name '*.cubin' 2>/dev/null | wc -l)" >> $O/session.txt
    export VS_GRASPS=${VS_GRASPS:-.devstage/run/demo_grasps_q4.npz}  # 1,024 --oversample 4 demo grasps, tiled
    # default: the ones an H100 made on 2026-12-24 (docs/experiments_gpu/2026-12-24d_h100/demo_grasps_q4.npz, committed);
    # without either file, the same command here first (seeded; 30.8 s of synthesis on an H100), its .npz kept (written
    # before the USD stage) and brought back (OUT/demo_grasps_q4.npz)
    q4=docs/experiments_gpu/2026-12-24d_h100/demo_grasps_q4.npz
    [ -f "$VS_GRASPS" ] || [ ! -f $q4 ] || { mkdir -p "$(dirname "$VS_GRASPS")" && cp $q4 "$VS_GRASPS"; }
    if [ ! -f "$VS_GRASPS" ]; then
      timeout $(cap 570 ${T_Q4:-150}) python3 -m bimanwarp.cli synth --batch 1024 --oversample 4 --device cuda \
        --out /tmp/bw/demo_q4/demo_grasps.usdc > $O/synth_q4.log 2>&1
      mkdir -p "$(dirname "$VS_GRASPS")" && cp /tmp/bw/demo_q4/demo_grasps.npz "$VS_GRASPS" && cp "$VS_GRASPS" $O/demo_grasps_q4.npz
      echo "q4 grasps: $(left 0 | tr -d -) s" >> $O/session.txt
    fi
    # defaults (from the tenth session of 2026-12-24): VB1 = 8,000 grasps with the defaults ("base": on CUDA the screen
    # at 5, "auto"; 505.6 grasps/s on an H100) alone. Each variant in its own process (VV1 of one variant; callv
    # again, or a loop of device_run.sh vsweep as docs/experiments_gpu/2026-12-24d_h100/ did): in one process every
    # variant after the first ran out of GPU memory at 8,000 (the first left 33.9 of 78.6 GiB free after its run, of
    # which 0.09 GiB was graph memory). Then VB2 (default 1,000) with the defaults (VC2: in chunks of that many)
    env OUT=$O/v1 VSUB_BATCH=${VB1:-8000} T_BVAL=${T_V1:-200} VPROF=${VPROF:-0} \
      VARIANTS="${VV1:-base}" tools/device_run.sh vsweep >> $O/session.txt 2>&1
    l=$(left 570); [ "$l" -gt 60 ] && env OUT=$O/v2 VSUB_BATCH=${VB2:-1000} VSUB_CHUNK=${VC2:-} T_BVAL=$l VPROF=0 \
      VARIANTS="${VV2:-base}" tools/device_run.sh vsweep >> $O/session.txt 2>&1
    echo "cubins compiled on this machine: $(find /root/.cache/warp -name '*.cubin' -newer /tmp/bw_wc_marker | wc -l)" >> $O/session.txt ;;
  callv2)
    # right after callv, on the machine it set up (no setup here): bench_validate.py at VB3 grasps with VV3's variants (OUT/v3)
    [ -d /root/site/warp ] || { echo "callv2: not the machine callv set up (a cold start): calls 1, 2 and callv first"; exit 3; }
    # GPU_TESTS=S: tests/gpu first, S s at most (OUT/gt); GPU_TEST_PATHS: which of them (default: the lift test's on CUDA,
    # the defaults of 2026-12-24 never run there before: Newton's State once per control step, early_convergence)
    export GPU_TEST_PATHS=${GPU_TEST_PATHS:-tests/gpu/test_validate_cuda.py}
    [ "${GPU_TESTS:-0}" -gt 0 ] && env OUT=$O/gt T_TESTS=$(cap 570 $GPU_TESTS) tools/device_run.sh tests >> $O/session.txt 2>&1
    export VS_GRASPS=${VS_GRASPS:-.devstage/run/demo_grasps_q4.npz}
    # (default: 14,000 grasps, one model: the screen at 5 with and without screen_early_step=80, the 14,000-grasp
    # counterpart of callv's 8,000-grasp lines, in one process; VB3=8000 VV3="$S6;base;$S6,park_unused=False;kept_scratch=False": the
    # options of the seventh session timed against the screen at 6; VB3=14000 VC3=7000 VV3="$S6;$S6,overlap_companion=True":
    # two models of 7,000, the first chunk's companion pass beside the second chunk's first run)
    l=$(left 570); [ "$l" -gt 60 ] && env OUT=$O/v3 VSUB_BATCH=${VB3:-14000} VSUB_CHUNK=${VC3:-} T_BVAL=$l VPROF=0 \
      VARIANTS="${VV3:-$S5,screen_early_step=80;$S5}" tools/device_run.sh vsweep >> $O/session.txt 2>&1 ;;
  setup)
    # (call 3 and callv): unpack + install
    cp .whl2/*.whl /root/stage/
    mkdir -p /root/site && cat /root/stage/site.part* | xz -dc | tar -x -C /root/site
    xz -dc .devstage/warp-clang.so.xz > /root/site/warp/bin/warp-clang.so
    # mujoco >= 4 is split into mujoco-core (the bindings; .whl) and a thin mujoco: pack.sh packs a mujoco 3.x beside it
    # (it pins the name mujoco), so the staged mujoco-core replaces that one
    if ls /root/stage/mujoco_core-*.whl >/dev/null 2>&1; then rm -rf /root/site/mujoco /root/site/mujoco.libs /root/site/mujoco-*.dist-info; fi
    python3 -m pip install -q --no-index --no-deps --target /root/site2 /root/stage/*.whl 2>&1 | tail -2
    mkdir -p "$BIMANWARP_CACHE" && cp -r .devstage/cache/. "$BIMANWARP_CACHE"/
    for d in kernels usd_assets; do [ -e bimanwarp/$d ] || ln -s ../$d bimanwarp/$d; done
    [ -d .devstage/wcache ] && bash "$0" callwc
    echo "setup $(left 0 | tr -d -) s"; exit 0 ;;
  call3)
    bash "$0" setup
    # #4 first, alone on the GPU (timings): the default (16 substeps, one MuJoCo-Warp collision pass per control step) against
    # a pass every substep (collide_every=1, the figures before 2026-12-24), an iteration cap, smaller solver buffers (MuJoCo-Warp's
    # dense solver kernels launch nworld x njmax threads; an overflow re-runs only its grasps) and against Newton's contacts, one collision pass per control step, on 1,000 demo grasps (.devstage/run/demo_grasps.npz, carried; VS_FIRST=0 skips it). It also compiles
    # MuJoCo-Warp's kernels for the jobs below.
    # VS_BATCH: the grasp counts timed (comma-separated; "1000,8000" with VS_VARIANTS=base: #4's two figures)
    # VS_GRASPS: the grasp file timed (default the 48 demo grasps, tiled)
    # VS_PROF: control steps of per-kernel timing per variant (default 1; 0 = none)
    [ "${VS_FIRST:-1}" = 1 ] && env OUT=$O/v0 VSUB_BATCH=${VS_BATCH:-1000} T_BVAL=${T_VS:-240} VPROF=${VS_PROF:-1} \
      VARIANTS="${VS_VARIANTS:-base;collide_every=1;iterations=4;njmax=128,nconmax=64;njmax=96,nconmax=64,iterations=4;collide_every=8;jacobian=dense;contacts=newton}" tools/device_run.sh vsweep >> $O/session.txt 2>&1
    tq=$(cap 480 ${Q_MAX:-200}); te=$(cap 420 ${EXP_MAX:-330}); td=$(left 520)
    # Q_STEP: which 1,024 demo grasps (device_run.sh quality = the defaults; q4 = --oversample 4, both protocols)
    [ "$tq" -gt 30 ] && ( env OUT=$O/q T_QUALITY=$tq tools/device_run.sh ${Q_STEP:-quality} >> $O/session.txt 2>&1 ) &
    [ "$te" -gt 30 ] && ( env OUT=$O/exp T_EXP=$te "${EX[@]}" tools/device_run.sh $SW1 >> $O/session.txt 2>&1
      l=$(left 545); [ "$l" -gt 30 ] && env OUT=$O/exp2 T_EXP=$l "${EX[@]}" tools/device_run.sh $SW2 >> $O/session.txt 2>&1 ) &
    # DS_OBJECTS=0: no dataset this session
    [ "$td" -gt 30 ] && [ "${DS_OBJECTS:-100}" -gt 0 ] && env OUT=$O/ds T_DATA=$td "${DS[@]}" tools/device_run.sh dspar pack >> $O/session.txt 2>&1
    wait ;;
  call4)
    n=$(python3 -c "import json;print(len(json.load(open('/tmp/bw/ds/manifest.json'))['objects']))" 2>/dev/null || echo 0)
    echo "dataset objects before: $n"
    # VS4_BATCH: the lift test timed first, alone on the GPU, at these grasp counts (the kernels call 3 compiled are cached)
    # (VS4_CHUNK: one model of that many grasps reused over the batch: the build against the world-step rate)
    [ -n "${VS4_BATCH:-}" ] && env OUT=$O/v4 VSUB_BATCH=$VS4_BATCH VSUB_CHUNK=${VS4_CHUNK:-} T_BVAL=${T_VS4:-200} VPROF=0 \
      VARIANTS="${VS4_VARIANTS:-base}" tools/device_run.sh vsweep >> $O/session.txt 2>&1
    [ "$n" -lt "${DS_OBJECTS:-100}" ] && env OUT=$O/ds T_DATA=${T_DS4:-150} "${DS[@]}" tools/device_run.sh dspar pack >> $O/session.txt 2>&1
    # one device_run.sh call per sweep: each gets what is left (one call with both gave each step the whole budget, and
    # call 4 ran past the tool's 600 s on 2026-12-21)
    ( env OUT=$O/exp T_EXP=$(left 540) "${EX[@]}" tools/device_run.sh $SW1 >> $O/session.txt 2>&1
      l=$(left 545); [ "$l" -gt 30 ] && env OUT=$O/exp2 T_EXP=$l "${EX[@]}" tools/device_run.sh $SW2 >> $O/session.txt 2>&1 ) &
    # TRAIN=0: no DDPM training (a session without a new dataset): tests/gpu beside the sweeps instead
    if [ "${TRAIN:-1}" = 0 ]; then
      env OUT=$O/gt T_TESTS=${T_TESTS:-240} tools/device_run.sh tests >> $O/session.txt 2>&1; wait
    else
    m=$(python3 -c "print(round(($(left 480)) / 60 - 1.2, 2))"); echo "train minutes: $m"
    TR=(DDPM_MIN=$m DDPM_STEPS=${NSTEPS:-13000} DDPM_BATCH=1024 DDPM_LR=1e-3 DDPM_LR_FINAL=1e-5 T_TRAIN=$(python3 -c "print(int($m * 60 + 60))"))
    # beside it, model B: the same training with DDPM_B's settings (default the 1,024-wide denoiser, which learned per step
    # as the default does in ~2.7x the steps on the CPU, README "The chain works once the network fits"; "" = none):
    # an A/B of the two on held-out objects in call 5
    # (its weights come back too, t2/model.pt: the better model on 2026-12-21, whose checkpoint stayed on the machine)
    [ -n "${DDPM_B-DDPM_WIDTHS=1024,1024,1024}" ] && ( env OUT=$O/t2 "${TR[@]}" DDPM_CKPT=/tmp/bw/ckpt_b ${DDPM_B-DDPM_WIDTHS=1024,1024,1024} \
      tools/device_run.sh train >> $O/session.txt 2>&1 ) &
    # and model C, the paper's CVAE baseline (DDPM_C, default DDPM_MODEL=cvae; "" = none) on the same data and split
    [ -n "${DDPM_C-DDPM_MODEL=cvae}" ] && ( env OUT=$O/t3 "${TR[@]}" DDPM_CKPT=/tmp/bw/ckpt_c ${DDPM_C-DDPM_MODEL=cvae} \
      DDPM_MODEL_OUT=0 tools/device_run.sh train >> $O/session.txt 2>&1 ) &
    env OUT=$O/t "${TR[@]}" tools/device_run.sh train >> $O/session.txt 2>&1
    wait
    fi ;;
  call5)
    # 25 held-out objects x 32 samples: ~6 s an object (sampling, post-process, a small lift test). Both models (plain; the
    # model B and the CVAE C of call 4, if trained) side by side: held-out, then 4x oversampled, T_DDPM s a piece. DDPM_PREC=1 adds the
    # denoising test, DDPM_SEEN training objects and DDPM_GUIDE a piece each (then lower T_DDPM: the call has 600 s)
    D=(T_DDPM=${T_DDPM:-150} DDPM_EVAL_GRASPS=${DDPM_EVAL_GRASPS:-32} DDPM_REFINE=" " DDPM_OVERSAMPLE=${DDPM_OVERSAMPLE-4} DDPM_PREC=${DDPM_PREC:-0} DDPM_SEEN=${DDPM_SEEN:-0})
    [ -f /tmp/bw/ckpt_b/last.pt ] && ( env OUT=$O/d2 "${D[@]}" DDPM_CKPT=/tmp/bw/ckpt_b tools/device_run.sh ddpm >> $O/session.txt 2>&1 ) &
    [ -f /tmp/bw/ckpt_c/last.pt ] && ( env OUT=$O/d3 "${D[@]}" DDPM_CKPT=/tmp/bw/ckpt_c tools/device_run.sh ddpm >> $O/session.txt 2>&1 ) &
    # tests/gpu (CUDA agreement, energy on CUDA, resumed CUDA training) beside them
    ( env OUT=$O/gt T_TESTS=${T_TESTS:-200} tools/device_run.sh tests >> $O/session.txt 2>&1 ) &
    env OUT=$O/d "${D[@]}" DDPM_GUIDE=${DDPM_GUIDE:-} tools/device_run.sh ddpm >> $O/session.txt 2>&1
    wait
    # sampling speed with the better model (B; #6's bench_sample was last timed with the library:20 model), then the sweep
    l=$(cap 560 120); [ -f /tmp/bw/ckpt_b/last.pt ] && [ "$l" -gt 60 ] && env OUT=$O/s DDPM_CKPT=/tmp/bw/ckpt_b T_SAMPLE=$l tools/device_run.sh sample >> $O/session.txt 2>&1
    l=$(left 560); [ "$l" -gt 90 ] && env OUT=$O/v VSUB_BATCH=1000 T_BVAL=$l VPROF=2 tools/device_run.sh vsweep >> $O/session.txt 2>&1 ;;
  callwc)
    mkdir -p /root/.cache/warp && cat .devstage/wcache/wcache.tar.xz.part* | xz -dc | tar -x -C /root/.cache/warp && du -sh /root/.cache/warp; exit 0 ;;
  *) echo "unknown step $step" >&2; exit 2 ;;
esac
# WCACHE=1 (call 4's default): Warp's kernel cache back as <= 3 parts of 15 MB (OUT/wc/; the tool's files are at most
# 16 MiB each); here: mkdir -p .devstage/wcache && cp <files_at>/wc/wcache.tar.xz.part* .devstage/wcache/, then `callwc`
if [ "${WCACHE:-$([ "$step" = call4 ] && echo 1 || echo 0)}" = 1 ] && [ -d /root/.cache/warp ] && [ "$(left 570)" -gt 0 ]; then
  tar -C /root/.cache/warp -cf - . | xz -T0 -6 > /tmp/wcache.tar.xz
  sz=$(stat -c %s /tmp/wcache.tar.xz); echo "warp kernel cache: $(du -sh /root/.cache/warp | cut -f1) -> $sz bytes (xz)"
  if [ "$sz" -le 45000000 ]; then mkdir -p "$O/wc" && split -b 15000000 -d /tmp/wcache.tar.xz "$O/wc/wcache.tar.xz.part"; fi
fi
echo "$step: $(left 0 | tr -d -) s"
# the tool brings back at most 8 files (2026-12-21: call 4's train logs and model, call 5's work files were left out): every
# file under 4 MB (logs, CSV, PNG, JSON, grasp sets, work files) goes into one bundle.tgz; larger ones (model .pt, a big
# dataset archive) and session.txt stay apart
(cd "$O" && find . -type f -size -4M ! -name session.txt ! -name bundle.tgz ! -path './wc/*' -print0 > /tmp/bw_bundle.lst &&
 [ -s /tmp/bw_bundle.lst ] && tar -czf bundle.tgz --null -T /tmp/bw_bundle.lst && xargs -0 rm -f < /tmp/bw_bundle.lst)
tail -n 60 "$O"/session.txt 2>/dev/null
