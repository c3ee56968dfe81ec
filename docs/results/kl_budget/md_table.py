"""The README table of a calibration CSV: python docs/results/kl_budget/md_table.py docs/results/kl_budget/results_clip.csv"""
import csv
import sys

rows = list(csv.DictReader(open(sys.argv[1])))
cols = [("kl_target","target"),("seed","seed"),("status","frames reached"),("kl_mean_2nd_half","KL mean"),("kl_ratio_to_target","/ target"),("kl_batch_median_2nd_half","KL batch median"),("kl_p90_2nd_half","KL p90"),("bursts_over_10x_target","bursts > 10x"),("beta_median_2nd_half","beta median"),("shift_sigma_abs_2nd_half","mean abs shift (sigma)"),("eval_return_final","eval return (last)")]
print("| " + " | ".join(c[1] for c in cols) + " |")
print("|" + "---|" * len(cols))
for r in rows:
    vals = []
    for k, _ in cols:
        v = r[k]
        if k == "status":
            v = v.replace("partial (", "").replace(" frames)", "") if v.startswith("partial") else "300000 (complete)"
        else:
            try:
                f = float(v)
                v = f"{f:.0f}" if k == "eval_return_final" else f"{f:.3g}"
            except ValueError:
                pass
        vals.append(v)
    print("| " + " | ".join(vals) + " |")
