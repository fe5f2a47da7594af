//! MiniLM embeddings in candle equal an independent float64 NumPy BERT over the same
//! weights (scripts/minilm_reference.py → tests/fixtures/minilm_reference.json).

use moco::encode::text::{cosine, TextEncoder, TEXT_DIM};

#[test]
fn embeddings_match_the_numpy_reference_and_rank_sensibly() {
    let enc = TextEncoder::load_default().unwrap();
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/minilm_reference.json");
    let reference: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let sentences = reference["sentences"].as_array().unwrap();
    assert_eq!(sentences.len(), 5);
    let texts: Vec<&str> = sentences.iter().map(|s| s["text"].as_str().unwrap()).collect();
    // One batch: the padded, masked batch must equal the one-at-a-time reference.
    let embs = enc.embed_batch(&texts).unwrap();
    for (s, e) in sentences.iter().zip(&embs) {
        let ids: Vec<u32> = s["token_ids"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap() as u32)
            .collect();
        assert_eq!(enc.token_ids(s["text"].as_str().unwrap()).unwrap(), ids);
        let want: Vec<f32> = s["embedding"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap() as f32)
            .collect();
        assert_eq!(e.len(), TEXT_DIM);
        let worst = e.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(worst < 1e-5, "{:?}: worst difference {worst}", s["text"]);
    }
    let walk = enc.embed("walk forwards").unwrap();
    let ahead = enc.embed("a person walks ahead").unwrap();
    let sit = enc.embed("sit down").unwrap();
    assert!(cosine(&walk, &ahead) > cosine(&walk, &sit) + 0.2);
    assert!(enc.embed("   ").unwrap_err().to_string().contains("empty prompt"));
}

#[test]
fn a_missing_model_folder_says_what_to_do() {
    let err = TextEncoder::load(std::path::Path::new("/nonexistent/minilm"))
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains("/nonexistent/minilm/config.json") && err.contains("scripts/setup"),
        "{err}"
    );
}
