# The paper's words for each claim of the Claims page (paper/supnerf-eccv2024.tex), and the release
# notes' (release/FORMAT.md): per claim its title and the passages quoted, each with where it stands.
# Read by supnerf_bench/claims/base.py (yaml.safe_load).
claims:
  '1':
    title: NeRF pose refinement has a narrow basin
    quotes:
    - where: Introduction (citing sec:GBP:impact)
      text: NeRF also struggles with large rotation errors. Sec. GBP:impact shows that NeRF typically requires the
        initial rotation error to be below 25 degrees, and the pose optimization cannot go lower than 7 degrees.
    - where: Appendix sec:GBP:impact, setups (ii)-(v)
      text: (ii) ... using the default O2C pose choice. The rotation exhibits some improvement, but not beyond <
        8 degrees. (iii) We test the rotation error at 0.4 radians, and while the rotation does improve, it appears
        to be unsatisfyingly slow ... (iv) Applying a longitudinal distance error with a ratio of 0.3, where T_o2c
        is randomly multiplied by a ratio of 0.7 or 1.3, does not effectively optimize the pose. ... (v) We conduct
        the same test as in (iv) using relative translation, which yields a certain amount of improvement in the
        translation, but it is still not satisfying
  '2':
    title: O2C beats C2O
    quotes:
    - where: Appendix sec:GBP:impact, setup (i)
      text: To verify our claim on the coordinate frame choice, we conduct a NeRF pose optimization in C2O using
        an initial rotation error of 0.2 radians. As expected, the rotation does not show any improvement.
    - where: Appendix sec:coord:choice (supp:select:frame)
      text: in practice, which is also verified by our ablation study, P_o2c indeed performs better than P_c2o.
  '3':
    title: The box code makes the refiner camera-invariant
    quotes:
    - where: Introduction
      text: the introduction of a novel projected-box representation in the iterative update refinement also enhances
        the generalization to novel data since the representation makes the deep pose refiner independent from camera
        intrinsic parameters.
    - where: sec:method, Pose Estimation Module
      text: Since this representation makes the deep pose refiner's task independent from camera intrinsic parameters,
        it leads to better generalization to different testing domains
  '4':
    title: The cross-task shortcut helps
    quotes:
    - where: sec:method, Cross-task Shortcut; tab:ablation:model:training
      text: 'This shortcut turns the conflict into a cooperative relationship, enhancing the joint training of different
        modules ... tab:ablation:model:training shows that SC consistently improves SUP-NeRF across all metrics
        on nuScenes. (RE FF|50it: w/o SC 10.12|9.22, with SC 7.01|7.07 deg.)'
  '5':
    title: Feed-forward pose is already beyond what NeRF refinement adds
    quotes:
    - where: Appendix, Impact of freezing pose updating during NeRF (tab:exp:ablation:freeze:pose)
      text: the integrated optimization of pose and shape within the NeRF framework sometimes causes deviations
        in the estimated pose from the actual pose, confirming our feed-forward pose estimation have reached a high
        accuracy beyond NeRF's capability to refine. By halting the pose update mechanism within NeRF, we can avert
        such decreases in pose accuracy.
  '6':
    title: SUP-NeRF's FF pose beats AutoRF from random starts, and generalises across datasets
    quotes:
    - where: Abstract; tab:exp:main:nusc, tab:exp:main:kitti, tab:exp:main:waymo
      text: 'SUP-NeRF exhibits exceptional cross-dataset generalization on the KITTI and Waymo datasets, surpassing
        prior methods with up to 50% reduction in rotation and translation error. (RE FF, nuScenes: AutoRF 87.52,
        SUP-NeRF 7.01 deg; KITTI 89.67 vs 6.79; Waymo 86.56 vs 10.01.)'
  '7':
    title: Where the release departs from the paper
    quotes:
    - where: release/FORMAT.md sections 4, 5; SPEC 6
      text: the release never calls .eval() ... the encoder's BN normalises with the statistics of the single input
        image (batch of 1) ... r = matrix_to_axis_angle(R) + d[0:3] ... (an additive update of the rotation vector,
        not a composition) ... its PSNR sums the squared error over the three channels before averaging over pixels
        (about 4.77 dB below a per-channel mean for the same render), its DE compares ray distance with lidar z-depth
    - where: sec:method (the paper's text for the rotation update)
      text: we convert the axis-angle space 3D rotation back to SO(3), compose it with the previous rotation to
        compute the new rotation state
  '8':
    title: SUP-NeRF's FF pose beats AutoRF started from FCOS3D detections (the headline)
    quotes:
    - where: sec:exp, nuScenes results (tab:exp:main:nusc)
      text: 'SUP-NeRF outperforms two baselines, AutoRF and its combination with FCOS3D on nuScenes val set. (FF
        means: RE AutoRF+FCOS3D 9.77, SUP-NeRF 7.01 deg; TE 0.85 vs 0.68 m.)'
