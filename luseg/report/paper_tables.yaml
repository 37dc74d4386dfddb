# The LuSeg paper's own results (Jiao et al., IROS 2025, arXiv 2503.11409), its Tables I-V, copied
# number for number. Percent (runtime: ms per frame). In the paper every method has an ImageNet-pretrained
# backbone, 480x640 inputs and is scored on the real LunarSeg test split (LESS renders) or on the real NPO
# test split; mAcc / mIoU / mF1 are means over the two obstacle classes ((88.35 + 97.23) / 2 = 92.79).
# The report prints these in their own block under each table and never mixes them with our numbers:
# our runs use a different (proxy) setup, so only orderings are compared.
source: "LuSeg paper, IROS 2025 (arXiv 2503.11409)"
main:            # Table I, real LunarSeg test split
  columns: [acc_negative, iou_negative, f1_negative, acc_positive, iou_positive, f1_positive, mAcc, mIoU, mF1]
  rows:
    PotCrackSeg: [93.37, 87.69, 93.44, 96.73, 93.43, 96.61, 95.05, 90.56, 95.03]
    CLFT:        [92.79, 87.55, 93.37, 94.88, 91.59, 95.61, 93.84, 89.57, 94.49]
    InconSeg:    [93.99, 87.62, 93.40, 97.31, 94.05, 96.94, 95.65, 90.84, 95.17]
    LuSeg:       [94.12, 88.35, 93.81, 98.91, 97.23, 98.59, 96.52, 92.79, 96.20]
per_scene:       # Table II, real LunarSeg test split, three metrics for each of the four scenes
  columns: [LR_mAcc, LR_mIoU, LR_mF1, LF_mAcc, LF_mIoU, LF_mF1, HR_mAcc, HR_mIoU, HR_mF1, HF_mAcc, HF_mIoU, HF_mF1]
  rows:
    PotCrackSeg: [94.42, 89.36, 94.37, 95.11, 90.98, 95.23, 94.57, 89.94, 94.68, 96.37, 92.33, 95.99]
    CLFT:        [92.83, 88.56, 93.92, 93.98, 89.81, 94.60, 93.58, 89.13, 94.24, 95.35, 91.21, 95.39]
    InconSeg:    [95.07, 89.89, 94.65, 95.78, 91.15, 95.33, 95.27, 90.39, 94.92, 96.61, 92.11, 95.87]
    LuSeg:       [96.21, 92.13, 95.86, 96.44, 92.72, 96.15, 96.27, 92.73, 96.17, 97.25, 93.99, 96.86]
npo:             # Table III, real NPO test split
  columns: [acc_negative, iou_negative, f1_negative, acc_positive, iou_positive, f1_positive, mAcc, mIoU, mF1]
  rows:
    PotCrackSeg: [89.01, 58.79, 74.04, 97.16, 91.70, 95.67, 93.09, 75.25, 84.86]
    CLFT:        [78.02, 60.87, 75.68, 93.34, 86.89, 92.98, 85.68, 73.88, 84.33]
    InconSeg:    [83.43, 74.51, 85.39, 95.87, 93.04, 96.38, 89.65, 83.74, 90.89]
    LuSeg:       [89.30, 76.80, 86.88, 97.20, 93.70, 96.75, 93.25, 85.25, 91.82]
ablation:        # Table IV, inputs and CDFM on both datasets; runtime ms (the table names no GPU, the text an RTX 4090)
  columns: [mAcc, mIoU, mF1, runtime_ms]
  rows:
    LunarSeg:
      "Depth only":       [95.61, 90.92, 95.14, 10.46]
      "RGB only":         [96.27, 91.79, 95.68, 14.41]
      "RGB+depth":        [95.89, 92.24, 95.88, 17.47]
      "RGB+depth+CDFM":   [96.52, 92.79, 96.20, 17.45]
    NPO:
      "Depth only":       [87.99, 69.49, 80.95, 7.69]
      "RGB only":         [93.17, 83.99, 91.03, 10.06]
      "RGB+depth":        [93.06, 84.56, 91.41, 12.94]
      "RGB+depth+CDFM":   [93.25, 85.25, 91.82, 12.93]
runtime:         # Table V, ms per frame on LunarSeg, on the paper's GPU (the table gives no input size)
  columns: [runtime_ms]
  rows:
    PotCrackSeg: [18.83]
    CLFT:        [12.25]
    InconSeg:    [23.87]
    LuSeg:       [17.45]
dataset:         # Section III, how many LunarSeg frames there are
  frames_per_scene: {LR: 1650, LF: 1270, HR: 1144, HF: 812}
  frames_with_negative: 4061
  frames_with_positive: 5143
