# The published numbers of SUP-NeRF (Guo et al., ECCV 2024), transcribed by hand from the paper's
# LaTeX source (shared/paper/supnerf-eccv2024.tex) and checked against SPEC section 7.
#
# The report prints these in rows labelled "paper" (e.g. "SUP-NeRF (paper)"), below the measured
# rows; they are never mixed into measured rows and never count for "best".
#
# Layout: a list of blocks, each transcribed from one table of the paper (`table` is its \label).
#   kind        main (a dataset's main table), ablation, or runtime
#   dataset     nuscenes | kitti | waymo (real datasets: the paper's val splits)
#   iterations  what each value list is aligned with: 0 = feed-forward (FF), k = after k iterations
#   rows        label: the row label in the toolkit's own naming (matches the measured rows' labels);
#               paper_label: the row as the paper names it; method: the toolkit method it
#               corresponds to (null: not in the toolkit's model zoo, kept for completeness but not
#               printed); ablation: null for the method as published, else the ablation kind
#               (freeze_pose, shortcut, pose_module, init, framework); metrics as lists, null = not reported.
# Metrics: psnr, depth_error (m), rot_error_deg, trans_error_m, psnr_c, depth_error_c (m).
# Obvious typesetting slips of the source are fixed and noted where they occur.
source: shared/paper/supnerf-eccv2024.tex
device: NVIDIA A5000

blocks:
  # --- Main tables, per iteration (appendix). The main paper's FF|50it tables (tab:exp:main:nusc,
  # tab:exp:main:kitti, tab:exp:main:waymo) hold the same FF and 50it values.
  - table: tab:exp:main:nusc:ext
    also: tab:exp:main:nusc
    kind: main
    dataset: nuscenes
    iterations: [0, 20, 50]
    rows:
      - {label: AutoRF, paper_label: AutoRF, method: autorf, ablation: null,
         psnr: [3.6, 7.9, 10.6], depth_error: [11.21, 10.61, 10.09], rot_error_deg: [87.52, 87.9, 88.07],
         trans_error_m: [6.04, 5.99, 5.95], psnr_c: [10.0, 9.4, 8.8], depth_error_c: [1.31, 1.36, 1.41]}
      - {label: AutoRF+FCOS3D, paper_label: AutoRF+FCOS3D, method: autorf-fcos, ablation: null,
         psnr: [7.5, 15.0, 17.2], depth_error: [1.34, 0.87, 0.81], rot_error_deg: [9.77, 10.00, 10.17],
         trans_error_m: [0.85, 0.81, 0.78], psnr_c: [9.8, 10.5, 10.5], depth_error_c: [1.29, 1.19, 1.16]}
      - {label: SUP-NeRF, paper_label: SUP-NeRF, method: supnerf, ablation: null,
         psnr: [10.5, 16.4, 18.8], depth_error: [0.69, 0.61, 0.60], rot_error_deg: [7.01, 7.01, 7.07],
         trans_error_m: [0.68, 0.70, 0.73], psnr_c: [10.6, 10.9, 10.9], depth_error_c: [1.22, 1.16, 1.14]}
      - {label: BootInv, paper_label: BootInv, method: bootinv, ablation: null,
         psnr: [9.4, 11.8, 14.3], depth_error: [5.01, 4.06, 3.56], rot_error_deg: [28.40, 28.41, 28.00],
         trans_error_m: [2.59, 2.78, 2.91], psnr_c: [10.9, 11.6, 11.8], depth_error_c: [1.37, 1.27, 1.35]}
      - {label: SUP-Boot, paper_label: SUP-Boot, method: sup-bootinv, ablation: null,
         psnr: [10.9, 13.0, 15.4], depth_error: [1.95, 1.79, 1.62], rot_error_deg: [7.11, 8.06, 8.40],
         trans_error_m: [0.64, 0.77, 1.00], psnr_c: [10.9, 11.6, 11.9], depth_error_c: [1.37, 1.34, 1.40]}
      - {label: GT(Frz)+BootInv, paper_label: GT(Frz)+BootInv, method: bootinv-pf, ablation: init,
         psnr: [10.9, 12.3, 14.1], depth_error: [1.42, 1.26, 1.10], rot_error_deg: [0.00, 0.00, 0.00],
         trans_error_m: [0.00, 0.00, 0.00], psnr_c: [10.9, 11.5, 11.7], depth_error_c: [1.37, 1.43, 1.63]}
      - {label: GT+BootInv, paper_label: GT+BootInv, method: bootinv, ablation: init,
         psnr: [10.9, 13.0, 15.4], depth_error: [1.42, 1.39, 1.42], rot_error_deg: [0.00, 3.29, 4.07],
         trans_error_m: [0.00, 0.50, 0.88], psnr_c: [10.9, 11.6, 11.9], depth_error_c: [1.37, 1.29, 1.34]}

  # Cross-dataset: trained on nuScenes, tested on KITTI. The source prints SUP-Boot's 50it DE as "2,21".
  - table: tab:exp:main:kitti:ext
    also: tab:exp:main:kitti
    kind: main
    dataset: kitti
    iterations: [0, 20, 50]
    rows:
      - {label: AutoRF, paper_label: AutoRF, method: autorf, ablation: null,
         psnr: [0.4, 4.6, 7.6], depth_error: [9.89, 9.28, 8.83], rot_error_deg: [89.67, 90.18, 90.42],
         trans_error_m: [6.16, 6.11, 6.07]}
      - {label: AutoRF+FCOS3D, paper_label: AutoRF+FCOS3D, method: autorf-fcos, ablation: null,
         psnr: [2.4, 11.2, 13.4], depth_error: [2.42, 1.81, 1.74], rot_error_deg: [11.95, 12.48, 12.5],
         trans_error_m: [2.2, 2.14, 2.09]}
      - {label: SUP-NeRF, paper_label: SUP-NeRF, method: supnerf, ablation: null,
         psnr: [4.0, 12.1, 14.1], depth_error: [2.19, 1.60, 1.54], rot_error_deg: [6.79, 6.78, 6.89],
         trans_error_m: [1.06, 1.04, 1.01]}
      - {label: BootInv, paper_label: BootInv, method: bootinv, ablation: null,
         psnr: [7.0, 10.0, 12.3], depth_error: [6.11, 4.96, 4.38], rot_error_deg: [15.52, 15.86, 15.76],
         trans_error_m: [3.97, 3.91, 3.90]}
      - {label: SUP-Boot, paper_label: SUP-Boot, method: sup-bootinv, ablation: null,
         psnr: [7.6, 10.4, 12.7], depth_error: [2.79, 2.34, 2.21], rot_error_deg: [9.16, 8.99, 8.84],
         trans_error_m: [1.15, 1.40, 1.67]}
      - {label: GT(Frz)+BootInv, paper_label: GT (Freeze)+BootInv, method: bootinv-pf, ablation: init,
         psnr: [8.3, 11.0, 13.1], depth_error: [1.33, 1.09, 0.82], rot_error_deg: [0.00, 0.00, 0.00],
         trans_error_m: [0.00, 0.00, 0.00]}
      - {label: GT+BootInv, paper_label: GT+BootInv, method: bootinv, ablation: init,
         psnr: [8.3, 11.4, 13.5], depth_error: [1.33, 1.10, 1.22], rot_error_deg: [0.00, 3.24, 4.02],
         trans_error_m: [0.00, 0.48, 0.89]}

  # Cross-dataset: trained on nuScenes, tested on Waymo.
  - table: tab:exp:main:waymo:ext
    also: tab:exp:main:waymo
    kind: main
    dataset: waymo
    iterations: [0, 20, 50]
    rows:
      - {label: AutoRF, paper_label: AutoRF, method: autorf, ablation: null,
         psnr: [0.6, 6.6, 9.8], depth_error: [6.76, 6.71, 6.53], rot_error_deg: [86.56, 87.39, 87.67],
         trans_error_m: [9.1, 9.11, 9.14]}
      - {label: AutoRF+FCOS3D, paper_label: AutoRF+FCOS3D, method: autorf-fcos, ablation: null,
         psnr: [6.2, 14.2, 16.5], depth_error: [2.43, 2.30, 2.32], rot_error_deg: [6.65, 7.27, 7.2],
         trans_error_m: [3.22, 3.25, 3.31]}
      - {label: SUP-NeRF, paper_label: SUP-NeRF, method: supnerf, ablation: null,
         psnr: [4.8, 14.4, 17.0], depth_error: [2.32, 1.67, 1.56], rot_error_deg: [10.01, 10.84, 10.6],
         trans_error_m: [1.68, 1.62, 1.54]}
      - {label: BootInv, paper_label: BootInv, method: bootinv, ablation: null,
         psnr: [8.1, 9.8, 11.0], depth_error: [8.85, 8.26, 8.20], rot_error_deg: [30.78, 31.08, 31.52],
         trans_error_m: [5.26, 5.63, 6.16]}
      - {label: SUP-Boot, paper_label: SUP-Boot, method: sup-bootinv, ablation: null,
         psnr: [8.6, 10.4, 11.9], depth_error: [5.36, 4.84, 4.38], rot_error_deg: [10.24, 10.41, 11.04],
         trans_error_m: [1.67, 2.03, 2.53]}
      - {label: GT(Frz)+BootInv, paper_label: GT(Frz)+BootInv, method: bootinv-pf, ablation: init,
         psnr: [9.2, 10.4, 11.4], depth_error: [3.16, 2.94, 2.44], rot_error_deg: [0.00, 0.00, 0.00],
         trans_error_m: [0.00, 0.00, 0.00]}
      - {label: GT+BootInv, paper_label: GT+BootInv, method: bootinv, ablation: init,
         psnr: [9.2, 10.9, 12.2], depth_error: [3.16, 3.15, 3.16], rot_error_deg: [0.00, 3.65, 4.56],
         trans_error_m: [0.00, 0.69, 1.34]}

  # --- Ablations. Rows with ablation null repeat the main tables and are not printed twice.
  # Frozen pose during test-time optimisation (PF); PSNR-C and DE-C are "NA" off nuScenes. The
  # KITTI (PF) row's FF PSNR and DE differ from the unfrozen row's FF in the source; kept as printed.
  - table: tab:exp:ablation:freeze:pose
    kind: ablation
    dataset: nuscenes
    iterations: [0, 20, 50]
    rows:
      - {label: SUP-NeRF (PF), paper_label: nuScenes (PF), method: supnerf, ablation: freeze_pose,
         psnr: [10.5, 16.1, 18.3], depth_error: [0.69, 0.64, 0.63], rot_error_deg: [7.01, 7.01, 7.01],
         trans_error_m: [0.68, 0.68, 0.68], psnr_c: [10.6, 10.8, 10.8], depth_error_c: [1.22, 1.18, 1.14]}
  - table: tab:exp:ablation:freeze:pose
    kind: ablation
    dataset: kitti
    iterations: [0, 20, 50]
    rows:
      - {label: SUP-NeRF (PF), paper_label: KITTI (PF), method: supnerf, ablation: freeze_pose,
         psnr: [4.1, 12.0, 13.7], depth_error: [2.15, 1.57, 1.54], rot_error_deg: [6.79, 6.79, 6.79],
         trans_error_m: [1.06, 1.06, 1.06]}
  - table: tab:exp:ablation:freeze:pose
    kind: ablation
    dataset: waymo
    iterations: [0, 20, 50]
    rows:
      - {label: SUP-NeRF (PF), paper_label: Waymo (PF), method: supnerf, ablation: freeze_pose,
         psnr: [4.8, 14.1, 16.3], depth_error: [2.32, 1.74, 1.72], rot_error_deg: [10.01, 10.01, 10.01],
         trans_error_m: [1.68, 1.68, 1.68]}

  # Initial pose under the SUP-NeRF framework (nuScenes, FF|50it). The source prints the FCOS3D row's
  # PSNR-C and DE-C as "9.8||10.5" and "1.29||1.16". MLP Pose's 50it RE and TE equal Corners+PnP's
  # in the source; kept as printed.
  - table: tab:ablation:pose:estimator
    kind: ablation
    dataset: nuscenes
    iterations: [0, 50]
    rows:
      - {label: SUP-NeRF (MLP pose), paper_label: MLP Pose, method: supnerf, ablation: pose_module,
         psnr: [1.2, 6.9], depth_error: [5.33, 4.41], rot_error_deg: [31.96, 24.57], trans_error_m: [5.53, 2.78],
         psnr_c: [9.8, 8.5], depth_error_c: [1.3, 1.4]}
      - {label: SUP-NeRF (Corners+PnP), paper_label: Corners+PnP, method: supnerf, ablation: pose_module,
         psnr: [7.2, 16.2], depth_error: [2.18, 1.83], rot_error_deg: [24.79, 24.57], trans_error_m: [2.82, 2.78],
         psnr_c: [9.9, 9.5], depth_error_c: [1.3, 1.3]}
      - {label: SUP-NeRF (GT init), paper_label: GT, method: supnerf, ablation: init,
         psnr: [10.0, 18.8], depth_error: [0.66, 0.53], rot_error_deg: [0.0, 2.11], trans_error_m: [0.0, 0.13],
         psnr_c: [10.9, 11.1], depth_error_c: [1.19, 1.14]}
      # "Random" and "FCOS3D" replace SUP-NeRF's pose estimator by a random / a detected start: the paper prints
      # exactly AutoRF's and AutoRF+FCOS3D's main-table rows for them, so those methods' runs measure them.
      - {label: Random pose (AutoRF), paper_label: Random, method: autorf, ablation: init,
         psnr: [3.6, 10.6], depth_error: [11.21, 10.09], rot_error_deg: [87.52, 88.07], trans_error_m: [6.04, 5.95],
         psnr_c: [9.1, 7.4], depth_error_c: [1.42, 1.82]}
      - {label: FCOS3D pose (AutoRF+FCOS3D), paper_label: FCOS3D, method: autorf-fcos, ablation: init,
         psnr: [7.5, 17.2], depth_error: [1.34, 0.81], rot_error_deg: [9.77, 10.17], trans_error_m: [0.85, 0.78],
         psnr_c: [9.8, 10.5], depth_error_c: [1.29, 1.16]}
      - {label: SUP-NeRF, paper_label: SUP-NeRF, method: supnerf, ablation: null,
         psnr: [10.5, 18.8], depth_error: [0.69, 0.60], rot_error_deg: [7.01, 7.07], trans_error_m: [0.68, 0.73],
         psnr_c: [10.6, 10.9], depth_error_c: [1.22, 1.14]}

  # Pose module alone (RE, TE), per dataset: a method's FF pose (NOCS+PnP is BootInv's, FCOS3D is
  # AutoRF+FCOS3D's start: on nuScenes and KITTI the paper prints their main-table FF RE and TE).
  # The paper does not name the iteration; the nuScenes
  # column equals the FF column of tab:ablation:pose:estimator, so it is filed as FF. SUP-NeRF's
  # Waymo TE (1.54) is its 50it value elsewhere (FF 1.68); kept as printed.
  - table: tab:ablation:pose:module
    kind: ablation
    dataset: nuscenes
    iterations: [0]
    rows:
      - {label: SUP-NeRF (MLP pose), paper_label: MLP Pose, method: supnerf, ablation: pose_module,
         rot_error_deg: [31.96], trans_error_m: [5.53]}
      - {label: SUP-NeRF (Corners+PnP), paper_label: Corners+PnP, method: supnerf, ablation: pose_module,
         rot_error_deg: [24.79], trans_error_m: [2.82]}
      - {label: NOCS+PnP (BootInv), paper_label: NOCS+PnP(BootInv), method: bootinv, ablation: pose_module,
         rot_error_deg: [28.40], trans_error_m: [2.59]}
      - {label: FCOS3D, paper_label: FCOS3D, method: autorf-fcos, ablation: pose_module,
         rot_error_deg: [9.77], trans_error_m: [0.85]}
      - {label: SUP-NeRF, paper_label: SUP-NeRF, method: supnerf, ablation: null,
         rot_error_deg: [7.01], trans_error_m: [0.68]}
  - table: tab:ablation:pose:module
    kind: ablation
    dataset: kitti
    iterations: [0]
    rows:
      - {label: SUP-NeRF (MLP pose), paper_label: MLP Pose, method: supnerf, ablation: pose_module,
         rot_error_deg: [37.58], trans_error_m: [5.31]}
      - {label: SUP-NeRF (Corners+PnP), paper_label: Corners+PnP, method: supnerf, ablation: pose_module,
         rot_error_deg: [35.10], trans_error_m: [3.55]}
      - {label: NOCS+PnP (BootInv), paper_label: NOCS+PnP(BootInv), method: bootinv, ablation: pose_module,
         rot_error_deg: [15.52], trans_error_m: [3.97]}
      - {label: FCOS3D, paper_label: FCOS3D, method: autorf-fcos, ablation: pose_module,
         rot_error_deg: [11.95], trans_error_m: [2.2]}
      - {label: SUP-NeRF, paper_label: SUP-NeRF, method: supnerf, ablation: null,
         rot_error_deg: [6.79], trans_error_m: [1.06]}
  - table: tab:ablation:pose:module
    kind: ablation
    dataset: waymo
    iterations: [0]
    rows:
      - {label: SUP-NeRF (MLP pose), paper_label: MLP Pose, method: supnerf, ablation: pose_module,
         rot_error_deg: [30.89], trans_error_m: [10.1]}
      - {label: SUP-NeRF (Corners+PnP), paper_label: Corners+PnP, method: supnerf, ablation: pose_module,
         rot_error_deg: [93.76], trans_error_m: [18.68]}
      - {label: NOCS+PnP (BootInv), paper_label: NOCS+PnP(BootInv), method: bootinv, ablation: pose_module,
         rot_error_deg: [23.66], trans_error_m: [3.47]}
      - {label: FCOS3D, paper_label: FCOS3D, method: autorf-fcos, ablation: pose_module,
         rot_error_deg: [6.65], trans_error_m: [3.22]}
      - {label: SUP-NeRF, paper_label: SUP-NeRF, method: supnerf, ablation: null,
         rot_error_deg: [10.01], trans_error_m: [1.54]}

  # Encoder / decoder / pose-module configurations (nuScenes, FF|50it); "w/o SC" = without the
  # cross-task shortcut.
  - table: tab:ablation:model:training
    kind: ablation
    dataset: nuscenes
    iterations: [0, 50]
    rows:
      - {label: SUP-NeRF w/o SC, paper_label: SUP-NeRF(E+D+P) w/o SC, method: supnerf, ablation: shortcut,
         psnr: [8.7, 18.0], depth_error: [0.94, 0.73], rot_error_deg: [10.12, 9.22], trans_error_m: [0.75, 0.74],
         psnr_c: [10.8, 10.9], depth_error_c: [1.23, 1.11]}
      - {label: CodeNeRF+PNet, paper_label: CodeNeRF(D)+PNet(E+P), method: codenerf-pnet, ablation: framework,
         psnr: [7.6, 16.0], depth_error: [0.87, 0.69], rot_error_deg: [10.57, 9.75], trans_error_m: [0.72, 0.76],
         psnr_c: [11.0, 11.2], depth_error_c: [1.01, 1.04]}
      - {label: AutoRF+PNet, paper_label: AutoRF(E+D)+PNet(E+P), method: autorf-pnet, ablation: framework,
         psnr: [9.7, 17.5], depth_error: [0.79, 0.66], rot_error_deg: [8.26, 7.87], trans_error_m: [0.7, 0.74],
         psnr_c: [5.6, 10.1], depth_error_c: [1.24, 1.16]}
      - {label: SUP-NeRF, paper_label: SUP-NeRF(E+D+P), method: supnerf, ablation: null,
         psnr: [10.5, 18.8], depth_error: [0.69, 0.60], rot_error_deg: [7.01, 7.07], trans_error_m: [0.68, 0.73],
         psnr_c: [10.6, 10.9], depth_error_c: [1.22, 1.14]}

  # The number of refiner iterations is ablated only in a figure (fig:exp:vary:dl:iter: best at 3);
  # it has no numbers to transcribe.

  # --- Run time: parameters (millions) and seconds per object on one A5000. The paper's "~" values
  # (hypothetical instant-NGP variants) are kept with approximate: true.
  - table: tab:run:time:ext
    also: tab:run:time
    kind: runtime
    rows:
      - {label: AutoRF+FCOS3D, paper_label: AutoRF+FCOS3D, method: autorf-fcos, params_m: 91.116,
         ff_s: 0.123, ff20_s: 0.714, ff50_s: 1.599,
         note: "36.166 + 54.950 M parameters (FCOS3D + AutoRF); FF 0.114 + 0.009 s"}
      - {label: SUP-NeRF, paper_label: SUP-NeRF, method: supnerf, params_m: 49.816,
         ff_s: 0.018, ff20_s: 0.608, ff50_s: 1.493,
         note: "encoder 0.009 s + 3 refiner iterations 0.009 s; 50 NeRF iterations 1.475 s"}
      - {label: BootInv, paper_label: BootInv, method: null, params_m: 182.616,
         ff_s: 0.156, ff20_s: 3.534, ff50_s: 8.601}
      - {label: SUP-Boot, paper_label: SUP-Boot, method: null, params_m: 57.580,
         ff_s: 0.018, ff20_s: 3.396, ff50_s: 8.463}
      - {label: FCOS3D+INGP (virtual), paper_label: FCOS3D+INGP(Virt), method: null, params_m: 100,
         ff_s: 0.123, ff20_s: 0.129, ff50_s: 0.138, approximate: true}
      - {label: SUP-INGP (virtual), paper_label: SUP-INGP(Virt), method: null, params_m: 50,
         ff_s: 0.018, ff20_s: 0.024, ff50_s: 0.033, approximate: true}
