use super::*;

fn img(gt: Vec<Seg>, pred: Vec<(Seg, f64)>) -> ImageEval {
    ImageEval {
        gt,
        scores: pred.iter().map(|p| p.1).collect(),
        pred: pred.into_iter().map(|p| p.0).collect(),
    }
}

const A: Seg = [0.0, 0.0, 10.0, 0.0];
const B: Seg = [0.0, 20.0, 10.0, 20.0];

#[test]
fn perfect_predictions_score_100() {
    let s = summary(&[img(vec![A, B], vec![(A, 0.9), (B, 0.8)])]);
    assert_eq!((s.sap5, s.sap10, s.sap15), (100.0, 100.0, 100.0));
}

#[test]
fn reversed_endpoints_match() {
    let rev = [A[2], A[3], A[0], A[1]];
    assert_eq!(sap(&[img(vec![A], vec![(rev, 0.5)])], 5.0).ap, 100.0);
}

#[test]
fn duplicate_of_one_gt_is_a_false_positive() {
    // Two GT, predictions: A (0.9), A again (0.8), B (0.7).
    // Order: TP, FP, TP → recall 0.5, 0.5, 1.0; precision 1, 0.5, 0.667.
    // Envelope from the right: 1, 0.667, 0.667 → AP = 0.5·1 + 0.5·0.667 = 0.8333.
    let c = sap(&[img(vec![A, B], vec![(A, 0.9), (A, 0.8), (B, 0.7)])], 10.0);
    assert!((c.ap - (50.0 + 50.0 * 2.0 / 3.0)).abs() < 1e-9, "{}", c.ap);
}

#[test]
fn nearest_gt_already_matched_means_false_positive_even_if_another_gt_is_close() {
    // GT A and A' (shifted by 1 in y, squared distance 2). Prediction P1 = A (0.9) takes A.
    // P2 is nearest to A (distance 0.5) though A' is also within 5: it is still FP.
    let a2: Seg = [0.0, 1.0, 10.0, 1.0];
    let p2: Seg = [0.0, 0.5, 10.0, 0.0]; // d(A) = 0.25, d(A') = 0.25 + 1 = 1.25
    let c = sap(&[img(vec![A, a2], vec![(A, 0.9), (p2, 0.8)])], 5.0);
    // TP then FP: recall 0.5, 0.5; precision 1, 0.5 → AP = 0.5·1 = 50.
    assert!((c.ap - 50.0).abs() < 1e-9, "{}", c.ap);
}

#[test]
fn ties_keep_file_order_within_and_across_images() {
    // Equal scores everywhere. Image 1: FP first then TP; image 2: TP.
    // Global order (stable): img1 FP, img1 TP, img2 TP → precision 0, 0.5, 0.667 with
    // recall 0, 0.5, 1 → envelope 0.667 → AP = 0.5·0.667 + 0.5·0.667 = 66.67.
    let far: Seg = [100.0, 100.0, 120.0, 100.0];
    let c = sap(&[img(vec![A], vec![(far, 0.5), (A, 0.5)]), img(vec![B], vec![(B, 0.5)])], 10.0);
    assert!((c.ap - 200.0 / 3.0).abs() < 1e-9, "{}", c.ap);
    // Swapping the file order of image 1 changes the result: TP, FP, TP → 83.33.
    let c = sap(&[img(vec![A], vec![(A, 0.5), (far, 0.5)]), img(vec![B], vec![(B, 0.5)])], 10.0);
    assert!((c.ap - (50.0 + 50.0 * 2.0 / 3.0)).abs() < 1e-9, "{}", c.ap);
}

#[test]
fn an_image_without_gt_only_adds_false_positives() {
    let c = sap(&[img(vec![A], vec![(A, 0.9)]), img(vec![], vec![(B, 0.95)])], 10.0);
    // FP (0.95) then TP: recall 0, 1; precision 0, 0.5 → AP = 1·0.5 = 50.
    assert!((c.ap - 50.0).abs() < 1e-9, "{}", c.ap);
}

#[test]
fn threshold_is_strict() {
    // Squared distance exactly 10 is not < 10.
    let p: Seg = [0.0, 5f64.sqrt(), 10.0, 5f64.sqrt()];
    assert_eq!(sap(&[img(vec![A], vec![(p, 1.0)])], 10.0).ap, 0.0);
    assert_eq!(sap(&[img(vec![A], vec![(p, 1.0)])], 15.0).ap, 100.0);
}

#[test]
fn oracle_puts_true_positives_first_and_equals_their_recall() {
    let g1: Seg = [10.0, 10.0, 50.0, 10.0];
    let g2: Seg = [10.0, 40.0, 50.0, 40.0];
    let g3: Seg = [90.0, 90.0, 100.0, 120.0];
    // Scores put a false positive first; g3 is never found.
    let a = img(
        vec![g1, g2, g3],
        vec![([70.0, 70.0, 80.0, 70.0], 0.9), (g1, 0.5), ([10.0, 41.0, 50.0, 41.0], 0.2), (g1, 0.1)],
    );
    let normal = sap(std::slice::from_ref(&a), 10.0).ap;
    let best = oracle(std::slice::from_ref(&a), 10.0);
    // Two TPs of three GT: precision 1 up to recall 2/3.
    assert!((best.ap - 100.0 * 2.0 / 3.0).abs() < 1e-9, "{}", best.ap);
    assert!(best.ap > normal);
    assert_eq!(best.precision[..2], [1.0, 1.0]);
    // At 0.5 the shifted one (distance 2) is no match: only g1 is recalled.
    assert!((oracle(std::slice::from_ref(&a), 0.5).ap - 100.0 / 3.0).abs() < 1e-9);
    let s = oracle_summary(&[a]);
    assert!(s.sap5 <= s.sap10 && s.sap10 <= s.sap15);
}
