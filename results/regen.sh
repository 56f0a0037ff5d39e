#!/bin/sh
# Regenerates every table in results/ from the run directories (see README.md here for the sweeps).
# `sh results/regen.sh json` instead rebuilds Table 1 and the reward-mode tables from the committed
# marl-eval JSON files, which hold every seed's curve (`macca table FILE.marl-eval.json` reads them
# back), with no run directories; it reproduces those files byte for byte.
set -e
M=${MACCA:-macca}
if [ "${1:-}" = json ]; then
  $M table results/table1.marl-eval.json --layout mpe --out results/table1
  $M table results/table1.marl-eval.json --layout mpe --last 20 --out results/table1-last20
  $M table results/rewards.marl-eval.json --layout rewards --out results/rewards
  $M table results/rewards.marl-eval.json --layout rewards --best --out results/rewards-best
  exit 0
fi
D="runs/sweep/cn-expert runs/sweep/cn-medium runs/sweep/cn-medium-replay runs/sweep/cn-random runs/sweep/pp-expert runs/sweep/world-expert runs/sweep/pp-medium runs/sweep/world-medium runs/sweep/pp-medium-replay runs/sweep/world-medium-replay runs/sweep/pp-random runs/sweep/world-random"
$M table $D --layout mpe --out results/table1
$M table $D --layout mpe --last 20 --out results/table1-last20
G="runs/sweep/cn-expert runs/sweep/cn-medium runs/sweep/pp-expert runs/sweep/world-expert"
$M table $G --layout rewards --out results/rewards
$M table $G --layout rewards --best --out results/rewards-best
A=runs/ablation/cn-expert/omar-macca
$M table runs/sweep/cn-expert/omar-macca $A-lambda1-* --layout lambda1 --out results/ablation-lambda1
$M table runs/sweep/cn-expert/omar-macca $A-graph-* $A-no-h-clip --layout graph --out results/ablation-graph
$M table runs/sweep/cn-expert/omar-macca $A-tcb --layout schedule --out results/ablation-schedule
$M table runs/ablation/cn-sparse-expert --layout sparse --out results/ablation-sparse
$M table runs/ablation/cn-sparse-expert --layout sparse --last 20 --out results/ablation-sparse-last20
if ls -d $A-lambda2-* >/dev/null 2>&1; then
  $M table runs/sweep/cn-expert/omar-macca $A-lambda2-* --layout lambda2 --out results/ablation-lambda2
fi
$M table runs/sweep/cn-expert/omar-macca $A-no-h-clip $(ls -d $A-h-* 2>/dev/null) --layout h --out results/ablation-h
